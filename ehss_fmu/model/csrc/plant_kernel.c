/* The plant's communication step in C: the same arithmetic as ehss_fmu/model/plant.py.

   ehss_plant_advance(c, t, h, u, F_ext, n, state) advances state = {y, v, p_L} from t
   over h [s] with u [V] and F_ext [N] held, in n DOP853 substeps (n <= 0: chosen from
   the state by the rule of make_substeps) and returns the count used. c holds the
   model's constants in the order of KERNEL_CONSTANTS in ehss_fmu/model/kernel.py.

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
    C_COUNT
};

#ifndef EHSS_KERNEL_HASH
#define EHSS_KERNEL_HASH "unknown"
#endif

int ehss_plant_constant_count(void) { return C_COUNT; }

/* The SHA-256 of the kernel's sources it was built from (the loader checks it). */
const char *ehss_plant_kernel_hash(void) { return EHSS_KERNEL_HASH; }

static void rhs(const double *c, double t, double y, double v, double p_L, double x_v,
                double F, double *out)
{
    double acc = c[C_A_M] * p_L - c[C_K_M] * y - c[C_B_M] * v - F - c[C_FD0_M];
    if (c[C_FDA_M] != 0.0) acc -= c[C_FDA_M] * sin(c[C_WF] * t);
    if (c[C_FC_M] != 0.0) acc -= c[C_FC_M] * tanh(v * c[C_INV_VS]);
    double direction = x_v >= 0.0 ? 1.0 : -1.0;
    double dp = c[C_DP_SUPPLY] - direction * p_L;
    double root = dp / pow(dp * dp + c[C_DP_REG] * c[C_DP_REG], 0.25);
    double flow = c[C_KQ] * x_v * root - c[C_A] * v - c[C_CT] * p_L + c[C_QD0];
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

static void substep(const double *c, double t, double *x, double dt, double x_v, double F,
                    const double *k1)
{
    double k[DOP_STAGES][3];
    k[0][0] = k1[0];
    k[0][1] = k1[1];
    k[0][2] = k1[2];
    for (int i = 1; i <= DOP_STAGES; ++i) {
        double s[3];
        for (int d = 0; d < 3; ++d) {
            int e = DOP_START[i];
            double sum = DOP_COEF[e] * k[DOP_INDEX[e]][d];
            for (++e; e < DOP_START[i + 1]; ++e) sum += DOP_COEF[e] * k[DOP_INDEX[e]][d];
            s[d] = x[d] + dt * sum;
        }
        if (i == DOP_STAGES) {
            x[0] = s[0];
            x[1] = s[1];
            x[2] = s[2];
        } else {
            rhs(c, t + DOP_C[i] * dt, s[0], s[1], s[2], x_v, F, k[i]);
        }
    }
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
