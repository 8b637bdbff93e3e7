/* The plant's communication step in C: the same arithmetic as ehss_fmu/model/plant.py.

   ehss_plant_advance(c, t, h, u, F_ext, n, state) advances state = {y, v, p_L} from t
   over h [s] with u [V] and F_ext [N] held, in n DOP853 substeps (n <= 0: chosen from
   the state by the rule of make_substeps) and returns the count used. c holds the
   model's constants in the order of KERNEL_CONSTANTS in ehss_fmu/model/kernel.py.
   ehss_plant_advance_valve does the same with the servo valve's spool dynamics,
   state = {y, v, p_L, x_v, w_v} (make_rhs_valve, make_substeps_valve).

   ehss_plant_step(c, io) and ehss_plant_step_valve(c, io) are the same two steps with
   every argument in one array, io = {t, h, u, F_ext, n, state..., x_v, Q_L}: the state
   advanced in place, then the valve opening and the load flow at the new state (what
   Plant.flow returns there). ctypes passes two arrays for a fifth of what it takes to
   convert seven checked arguments (0.5 against 3.3 us per call, measured).

   Every expression keeps the Python code's operand order and the tableau sums run over
   the same nonzero entries in the same order, so the results agree with the pure-Python
   path to rounding (bit for bit where libm's sin/tanh/pow agree; build without
   floating-point contraction: -ffp-contract=off). */
#include <math.h>

#include "dop853_tableau.h"

enum {
    C_A_M, C_K_M, C_B_M, C_FC_M, C_INV_VS, C_FD0_M, C_FDA_M, C_WF, C_QD0, C_QDA, C_WQ,
    C_GAIN, C_A, C_CT, C_DP_SUPPLY, C_KQ, C_DP_REG,
    C_H_MAX, C_KPQ, C_BASE, C_BAND, C_BAND_DV, C_STIFF_STEP, C_MAX_SUBSTEPS,
    C_U_MAX, C_KV, C_INV_M,
    C_FST_M, C_INV_VST, C_W2, C_ZW2, C_X_MAX, C_BASE_V, C_VALVE_ACC, C_VALVE_STEP,
    C_SP_KIND, C_SP_A, C_SP_B, C_SP_SCAN, C_BISECTIONS, C_MAX_EVENTS, C_MAX_FOUND,
    C_COUNT
};

#ifndef EHSS_KERNEL_HASH
#define EHSS_KERNEL_HASH "unknown"
#endif

int ehss_plant_constant_count(void) { return C_COUNT; }

/* The SHA-256 of the kernel's sources it was built from (the loader checks it). */
const char *ehss_plant_kernel_hash(void) { return EHSS_KERNEL_HASH; }

/* Q_L = k_q x_v sroot(dp_supply - sign(x_v) p_L) (hydraulics.load_flow). */
static double load_flow(const double *c, double x_v, double p_L)
{
    double direction = x_v >= 0.0 ? 1.0 : -1.0;
    double dp = c[C_DP_SUPPLY] - direction * p_L;
    double root = dp / pow(dp * dp + c[C_DP_REG] * c[C_DP_REG], 0.25);
    return c[C_KQ] * x_v * root;
}

static void rhs(const double *c, double t, double y, double v, double p_L, double x_v,
                double F, double *out)
{
    double acc = c[C_A_M] * p_L - c[C_K_M] * y - c[C_B_M] * v - F - c[C_FD0_M];
    if (c[C_FDA_M] != 0.0) acc -= c[C_FDA_M] * sin(c[C_WF] * t);
    if (c[C_FST_M] != 0.0) {
        double s = v * c[C_INV_VST];
        acc -= (c[C_FC_M] + c[C_FST_M] * exp(-(s * s))) * tanh(v * c[C_INV_VS]);
    } else if (c[C_FC_M] != 0.0) {
        acc -= c[C_FC_M] * tanh(v * c[C_INV_VS]);
    }
    double flow = load_flow(c, x_v, p_L) - c[C_A] * v - c[C_CT] * p_L + c[C_QD0];
    if (c[C_QDA] != 0.0) flow += c[C_QDA] * sin(c[C_WQ] * t);
    out[0] = v;
    out[1] = acc;
    out[2] = c[C_GAIN] * flow;
}

static int substep_count(const double *c, double h, double x_v, double v, double p_L,
                         double dv_dt, double dp_dt)
{
    double limit = c[C_MAX_SUBSTEPS];
    double n = ceil(h / c[C_H_MAX] - 1e-9);
    double drop = c[C_DP_SUPPLY] - (x_v >= 0.0 ? p_L : -p_L);
    double near = fabs(drop) - fabs(dp_dt) * h;
    double dp = near > 0.0 ? near : 0.0;
    double reg2 = c[C_DP_REG] * c[C_DP_REG];
    double q = dp * dp + reg2;
    double slope = (0.5 * dp * dp + reg2) / (q * pow(q, 0.25));
    double rate = c[C_BASE] + c[C_KPQ] * fabs(x_v) * slope;
    double m = ceil(h * rate / c[C_STIFF_STEP]);
    if (m > n) n = m;
    /* The velocity change the step can reach: the pressure rate changes the acceleration
       within the step too (a valve reversal does it within one step). */
    double reach = fabs(dv_dt) * h + 0.5 * c[C_A_M] * fabs(dp_dt) * h * h;
    if (fabs(v) - reach < c[C_BAND]) {
        m = ceil(reach / c[C_BAND_DV]);
        if (m > n) n = m;
    }
    if (!(n <= limit)) n = limit; /* also a NaN rate */
    return n < 1.0 ? 1 : (int)n;
}

/* The right-hand side with the spool {x_v, w_v} = x[3], x[4] driven towards x_cmd. */
static void rhs_valve(const double *c, double t, const double *x, double x_cmd, double F,
                      double *out)
{
    double x_max = c[C_X_MAX];
    double x_v = x[3];
    double x_o = x_v > x_max ? x_max : (x_v < -x_max ? -x_max : x_v);
    rhs(c, t, x[0], x[1], x[2], x_o, F, out);
    out[3] = x[4];
    out[4] = c[C_W2] * (x_cmd - x_v) - c[C_ZW2] * x[4];
}

/* One DOP853 substep of dim = 3 states (x_v the opening) or 5 (x_v the spool's command). */
static void substep_n(const double *c, double t, double *x, double dt, double x_v, double F,
                      const double *k1, int dim)
{
    double k[DOP_STAGES][5];
    for (int d = 0; d < dim; ++d) k[0][d] = k1[d];
    for (int i = 1; i <= DOP_STAGES; ++i) {
        double s[5];
        for (int d = 0; d < dim; ++d) {
            int e = DOP_START[i];
            double sum = DOP_COEF[e] * k[DOP_INDEX[e]][d];
            for (++e; e < DOP_START[i + 1]; ++e) sum += DOP_COEF[e] * k[DOP_INDEX[e]][d];
            s[d] = x[d] + dt * sum;
        }
        if (i == DOP_STAGES) {
            for (int d = 0; d < dim; ++d) x[d] = s[d];
        } else if (dim == 5) {
            rhs_valve(c, t + DOP_C[i] * dt, s, x_v, F, k[i]);
        } else {
            rhs(c, t + DOP_C[i] * dt, s[0], s[1], s[2], x_v, F, k[i]);
        }
    }
}

static void substep(const double *c, double t, double *x, double dt, double x_v, double F,
                    const double *k1)
{
    substep_n(c, t, x, dt, x_v, F, k1, 3);
}

static int substep_count_valve(const double *c, double h, double x_cmd, double x_v,
                               double w_v, double v, double p_L, double dv_dt, double dp_dt)
{
    double limit = c[C_MAX_SUBSTEPS];
    double n = ceil(h / c[C_H_MAX] - 1e-9);
    double x_o = fabs(x_v);
    if (x_o > c[C_X_MAX]) x_o = c[C_X_MAX];
    if (fabs(x_cmd) > x_o) x_o = fabs(x_cmd);
    double near = c[C_DP_SUPPLY] - fabs(p_L) - fabs(dp_dt) * h; /* either metering edge */
    double dp = near > 0.0 ? near : 0.0;
    double reg2 = c[C_DP_REG] * c[C_DP_REG];
    double q = dp * dp + reg2;
    double slope = (0.5 * dp * dp + reg2) / (q * pow(q, 0.25));
    double rate = c[C_BASE_V] + c[C_KPQ] * x_o * slope;
    double m = ceil(h * rate / c[C_STIFF_STEP]);
    if (m > n) n = m;
    m = ceil(h * c[C_VALVE_ACC] / c[C_VALVE_STEP]);
    if (m > n) n = m;
    /* The spool's travel within the step (make_substeps_valve). */
    double e0 = fabs(x_cmd - x_v);
    double wh = fabs(w_v) * h;
    double travel = 2.0 * e0 + wh;
    double early = wh + 0.5 * (c[C_W2] * e0 + c[C_ZW2] * fabs(w_v)) * h * h;
    if (early < travel) travel = early;
    double dp_reach = fabs(dp_dt) + c[C_KPQ] * sqrt(c[C_DP_SUPPLY] + fabs(p_L)) * travel;
    double reach = fabs(dv_dt) * h + 0.5 * c[C_A_M] * dp_reach * h * h;
    if (fabs(v) - reach < c[C_BAND]) {
        m = ceil(reach / c[C_BAND_DV]);
        if (m > n) n = m;
    }
    if (!(n <= limit)) n = limit; /* also a NaN rate */
    return n < 1.0 ? 1 : (int)n;
}

int ehss_plant_advance(const double *c, double t, double h, double u, double F_ext, int n,
                       double *state)
{
    double u_max = c[C_U_MAX];
    double x_v = c[C_KV] * (u > u_max ? u_max : (u < -u_max ? -u_max : u));
    double F = F_ext * c[C_INV_M];
    double k1[3];
    rhs(c, t, state[0], state[1], state[2], x_v, F, k1);
    if (n <= 0) n = substep_count(c, h, x_v, state[1], state[2], k1[1], k1[2]);
    double dt = h / n;
    substep(c, t, state, dt, x_v, F, k1);
    for (int i = 1; i < n; ++i) {
        double ti = t + i * dt;
        rhs(c, ti, state[0], state[1], state[2], x_v, F, k1);
        substep(c, ti, state, dt, x_v, F, k1);
    }
    return n;
}

int ehss_plant_step(const double *c, double *io)
{
    int n = ehss_plant_advance(c, io[0], io[1], io[2], io[3], (int)io[4], io + 5);
    double u = io[2], u_max = c[C_U_MAX];
    double x_v = c[C_KV] * (u > u_max ? u_max : (u < -u_max ? -u_max : u));
    io[8] = x_v; /* Plant.flow at the new state */
    io[9] = load_flow(c, x_v, io[7]);
    return n;
}

/* The spool's free response e = x_v - x_cmd at tau (make_spool_events). */
static double spool_free(const double *c, double e0, double c1, double c2, double tau)
{
    double kind = c[C_SP_KIND], a = c[C_SP_A], b = c[C_SP_B];
    if (kind == 0.0) return exp(-(a * tau)) * (e0 * cos(b * tau) + c1 * sin(b * tau));
    if (kind == 1.0) return exp(-(a * tau)) * (e0 + c1 * tau);
    return c1 * exp(a * tau) + c2 * exp(b * tau);
}

#define FOUND_CAP 256

/* The times in (0, h) at which the spool crosses x_v = 0 or +-x_max, sorted, into out;
   returns their count (make_spool_events, operand for operand). */
static int spool_events(const double *c, double h, double x_cmd, double x_v, double w_v,
                        double *out)
{
    double kind = c[C_SP_KIND], a = c[C_SP_A], b = c[C_SP_B];
    double e0 = x_v - x_cmd, c1, c2 = 0.0;
    if (kind == 0.0) {
        c1 = (w_v + a * e0) / b;
    } else if (kind == 1.0) {
        c1 = w_v + a * e0;
    } else {
        c1 = (w_v - b * e0) / (a - b);
        c2 = (a * e0 - w_v) / (a - b);
    }
    double levels[3] = {0.0, c[C_X_MAX], -c[C_X_MAX]};
    int max_found = (int)c[C_MAX_FOUND];
    if (max_found > FOUND_CAP) max_found = FOUND_CAP;
    int bisections = (int)c[C_BISECTIONS];
    double found[FOUND_CAP];
    int nf = 0;
    int prev[3];
    for (int j = 0; j < 3; ++j) prev[j] = (x_cmd - levels[j]) + e0 > 0.0;
    int n = 8 + (int)ceil(c[C_SP_SCAN] * h);
    double lo_tau = 0.0;
    for (int i = 1; i <= n; ++i) {
        double tau = h * i / n;
        double ei = spool_free(c, e0, c1, c2, tau);
        for (int j = 0; j < 3; ++j) {
            double offset = x_cmd - levels[j];
            int above = offset + ei > 0.0;
            if (above != prev[j] && nf < max_found) {
                double lo = lo_tau, hi = tau;
                int side = prev[j];
                for (int k = 0; k < bisections; ++k) {
                    double mid = 0.5 * (lo + hi);
                    if ((offset + spool_free(c, e0, c1, c2, mid) > 0.0) == side)
                        lo = mid;
                    else
                        hi = mid;
                }
                found[nf++] = 0.5 * (lo + hi);
            }
            prev[j] = above;
        }
        lo_tau = tau;
    }
    for (int i = 1; i < nf; ++i) { /* insertion sort */
        double x = found[i];
        int k = i - 1;
        while (k >= 0 && found[k] > x) {
            found[k + 1] = found[k];
            --k;
        }
        found[k + 1] = x;
    }
    int count = 0, max_events = (int)c[C_MAX_EVENTS];
    double edge = 1e-9 * h;
    for (int i = 0; i < nf; ++i) {
        double r = found[i];
        if (edge < r && r < h - edge && (count == 0 || r - out[count - 1] > edge) &&
            count < max_events)
            out[count++] = r;
    }
    return count;
}

int ehss_plant_advance_valve(const double *c, double t, double h, double u, double F_ext,
                             int n, double *state)
{
    double u_max = c[C_U_MAX];
    double x_cmd = c[C_KV] * (u > u_max ? u_max : (u < -u_max ? -u_max : u));
    double F = F_ext * c[C_INV_M];
    double k1[5];
    rhs_valve(c, t, state, x_cmd, F, k1);
    if (n <= 0)
        n = substep_count_valve(c, h, x_cmd, state[3], state[4], state[1], state[2], k1[1],
                                k1[2]);
    double bounds[FOUND_CAP + 2];
    bounds[0] = 0.0;
    int nb = 1 + spool_events(c, h, x_cmd, state[3], state[4], bounds + 1);
    bounds[nb++] = h;
    for (int j = 0; j < nb - 1; ++j) {
        double start = bounds[j];
        double length = bounds[j + 1] - start;
        double m = ceil(n * length / h - 1e-9); /* the step's substep size, per segment */
        if (m < 1.0) m = 1.0;
        int mi = (int)m;
        double dt = length / m;
        double ts = t + start;
        if (j > 0) rhs_valve(c, ts, state, x_cmd, F, k1);
        substep_n(c, ts, state, dt, x_cmd, F, k1, 5);
        for (int i = 1; i < mi; ++i) {
            double ti = ts + i * dt;
            rhs_valve(c, ti, state, x_cmd, F, k1);
            substep_n(c, ti, state, dt, x_cmd, F, k1, 5);
        }
    }
    return n;
}

int ehss_plant_step_valve(const double *c, double *io)
{
    int n = ehss_plant_advance_valve(c, io[0], io[1], io[2], io[3], (int)io[4], io + 5);
    double x_v = io[8], x_max = c[C_X_MAX];
    io[10] = x_v; /* Plant.flow at the new state: the spool's opening, clipped */
    io[11] = load_flow(c, x_v > x_max ? x_max : (x_v < -x_max ? -x_max : x_v), io[7]);
    return n;
}
