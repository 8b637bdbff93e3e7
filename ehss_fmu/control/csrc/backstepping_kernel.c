/* One sample of the backstepping family (bc, anc, ndo_anc) in C: the same arithmetic as
   Backstepping._step_python in ehss_fmu/control/backstepping.py and the blocks it calls
   (ConstraintMap, IdentityMap, RBFNetwork, MLPAdaptiveLaw, DisturbanceObserver,
   SecondOrderFilter, ValveGainEstimator in blocks.py, NominalModel in nominal.py,
   ReferenceGovernor in governor.py, orifice_root in model/hydraulics.py, shift_jet in
   signals.py, minmod in scalar.py).

   ehss_ctrl_step(c, s) takes the measurements (y, v, p_L) and the reference jet
   (y_d, dy_d, ddy_d, dddy_d) from s, returns u [V] and writes u and the 20 internals
   (in the order of BACKSTEPPING_INTERNALS) to s; inputs and outputs sit in the state
   array because ctypes passes two array arguments for a fraction of what seven doubles
   cost. c holds the constants in the order of KERNEL_CONSTANTS in
   ehss_fmu/control/kernel.py (taken from the Python objects, so no constant is computed
   here), s the controller's state in the order of KERNEL_STATE.

   Every expression keeps the Python code's operand order (Python evaluates a * b * c
   as (a * b) * c, x ** 2 as pow(x, 2.0)), min/max/clip keep Python's choice between
   equal or unordered operands, and the build has no floating-point contraction
   (-ffp-contract=off): the results agree with the pure-Python path bit for bit where
   libm is the one Python uses (a test checks 1e-12 relative). */
#include <math.h>

#define MAX_CENTRES 15
/* The commands the law remembers for a lag bank started during a run (kernel.LAG_RING). */
#define LAG_RING 64

enum {
    C_K, C_B, C_M, C_TH1, C_TH2, C_BG, C_P_TO_X3, C_X3_TO_P, C_DP_SUPPLY, C_DP_REG, C_H,
    C_SAMPLE_DELAY, C_USE_NN, C_USE_NDO, C_CONSTRAINED, C_HAS_GOV,
    C_K1, C_K2, C_K3, C_COUPLING, C_LAM1, C_LAM2, C_LAM3, C_KNEE, C_NN_CAP,
    C_RHO1, C_RHO2, C_RHO3,
    C_BAND1_LO, C_BAND1_HI, C_BAND2_LO, C_BAND2_HI, C_BAND3_LO, C_BAND3_HI,
    C_KAPPA1, C_KAPPA2, C_KAPPA3, C_NDO_DECAY1, C_NDO_DECAY2, C_NDO_DECAY3,
    C_NDO_H1, C_NDO_H2, C_NDO_H3,
    C_RBF_K, C_N_CENTRES, C_SCALE1, C_SCALE2, C_SCALE3,
    C_LAW_DEN1, C_LAW_DEN2, C_LAW_DEN3, C_LAW_DECAY1, C_LAW_DECAY2, C_LAW_DECAY3,
    C_LAW_GAIN1, C_LAW_GAIN2, C_LAW_GAIN3,
    C_F1_P0, C_F1_P1, C_F1_P2, C_F1_P3, C_F1_G0, C_F1_G1, C_F1_RAMP,
    C_F2_P0, C_F2_P1, C_F2_P2, C_F2_P3, C_F2_G0, C_F2_G1, C_F2_RAMP,
    C_GOV_K1, C_GOV_K2, C_GOV_K3, C_GOV_H, C_GOV_ZONE, C_GOV_WIDTH, C_SPRING,
    C_GY_LO, C_GY_HI, C_GV_LO, C_GV_HI, C_GP_LO, C_GP_HI,
    C_W1, C_W2, C_W3, C_U_LO, C_U_HI, C_TAU_B, C_LEAD, C_LEAD_SHARE, C_LEAD_TRUST, C_MOVE_SCALE,
    C_NDO_LAG,
    C_VG_PRIOR, C_VG_LO, C_VG_HI, C_VG_MIN, C_VG_MAX, C_PREDICT_CHANGE, C_FF_REFERENCE,
    C_VG_SPREAD, C_VG_SPREAD_WEIGHT, C_MISS_MARGIN, C_LAG_DETECT, C_LAG_K1, C_LAG_K2, C_LAG_K3,
    C_MAP0, /* 4 maps of MAP_SIZE: kind (0 identity, 1 symmetric, 2 asymmetric), c_a, c_b,
               x_hi, x_lo (to_x's limits), hi, lo (the clip's limits) */
    C_CENTRES = C_MAP0 + 4 * 7,
    C_COUNT = C_CENTRES + MAX_CENTRES
};
enum { M_KIND, M_CA, M_CB, M_XHI, M_XLO, M_HI, M_LO, MAP_SIZE };

enum {
    S_EST1, S_EST2, S_EST3, S_XPREV1, S_XPREV2, S_XPREV3, S_NDO_STARTED,
    S_PREV1, S_PREV2, S_PREV3, S_HAS_PREV,
    S_SAMPLES, S_TRUST1, S_TRUST2, S_TRUST3,
    S_GD0, S_GD1, S_GD2, S_GSTARTED, S_ACT1, S_ACT2, S_ACT3,
    S_F1_Q1, S_F1_R2, S_F1_STARTED, S_F2_Q1, S_F2_R2, S_F2_STARTED,
    S_TH1, S_TH2, S_TH3, S_U1, S_U2, S_NEEDS_U, S_X3_PRED, S_D3_LAST, S_D3_STEP, S_X3_ERROR_LAST,
    S_VG_Q1, S_VG_Q2, S_VG_Q3, S_VG_P1, S_VG_P2, S_VG_P3, S_VG_N, S_VG_SXX, S_VG_SXY, S_MODE,
    S_RING_AT, S_RING0, /* the last LAG_RING commands, the newest at S_RING0 + ring_at - 1 */
    S_RING_END = S_RING0 + LAG_RING - 1,
    /* the step's inputs (measurements, reference jet) and outputs (u, the internals) */
    S_IN_Y, S_IN_V, S_IN_P, S_IN_R0, S_IN_R1, S_IN_R2, S_IN_R3, S_OUT_U, S_OUT0,
    S_COUNT = S_OUT0 + 20
};

#ifndef EHSS_KERNEL_HASH
#define EHSS_KERNEL_HASH "unknown"
#endif

int ehss_ctrl_constant_count(void) { return C_COUNT; }
int ehss_ctrl_state_count(void) { return S_COUNT; }

/* The SHA-256 of the kernel's source it was built from (the loader checks it). */
const char *ehss_ctrl_kernel_hash(void) { return EHSS_KERNEL_HASH; }

/* ---------------------------------------------------------------- nominal model */
static double f2_of(const double *c, double x1, double x2)
{
    return -(c[C_K] * x1 + c[C_B] * x2) / c[C_M];
}

static double f3_of(const double *c, double x2, double x3)
{
    return -c[C_TH1] * x2 - c[C_TH2] * x3;
}

static double orifice_root(double p_L, double direction, double dp_supply, double dp_reg)
{
    double dp = dp_supply - direction * p_L;
    return dp / pow(dp * dp + dp_reg * dp_reg, 0.25);
}

static double g3_of(const double *c, double x3, double sign)
{
    double p_L = c[C_X3_TO_P] * x3;
    double direction = sign >= 0.0 ? 1.0 : -1.0;
    return c[C_BG] * orifice_root(p_L, direction, c[C_DP_SUPPLY], c[C_DP_REG]);
}

static void predict(const double *c, double *x, double u, const double *D, double h)
{
    const int substeps = 4;
    double x1 = x[0], x2 = x[1], x3 = x[2];
    double D1 = D[0], D2 = D[1], D3 = D[2];
    double dt = h / substeps;
    double half = 0.5 * dt;
    double K = c[C_K], B = c[C_B], m = c[C_M];
    double th1 = c[C_TH1], th2 = c[C_TH2], b = c[C_BG];
    double to_p = c[C_X3_TO_P], dp_supply = c[C_DP_SUPPLY], dp_reg = c[C_DP_REG];
    double direction = u >= 0.0 ? 1.0 : -1.0;
    for (int i = 0; i < substeps; i++) {
        double a1 = x2 + D1;
        double a2 = x3 + -(K * x1 + B * x2) / m + D2;
        double g = b * orifice_root(to_p * x3, direction, dp_supply, dp_reg);
        double a3 = -th1 * x2 - th2 * x3 + g * u + D3;
        double y1 = x1 + dt * a1, y2 = x2 + dt * a2, y3 = x3 + dt * a3;
        double b1 = y2 + D1;
        double b2 = y3 + -(K * y1 + B * y2) / m + D2;
        g = b * orifice_root(to_p * y3, direction, dp_supply, dp_reg);
        double b3 = -th1 * y2 - th2 * y3 + g * u + D3;
        x1 += half * (a1 + b1);
        x2 += half * (a2 + b2);
        x3 += half * (a3 + b3);
    }
    x[0] = x1;
    x[1] = x2;
    x[2] = x3;
}

/* ---------------------------------------------------------------- constraint maps */
static double map_clip(const double *mp, double x)
{
    if (mp[M_KIND] == 0.0) return x;
    if (x >= mp[M_HI]) return mp[M_HI];
    if (x <= mp[M_LO]) return mp[M_LO];
    return x;
}

static double map_to_x(const double *mp, double s)
{
    double x;
    if (mp[M_KIND] == 0.0) return s;
    if (mp[M_KIND] == 1.0) {
        x = mp[M_CB] * tanh(s);
    } else {
        double ca = mp[M_CA], cb = mp[M_CB];
        if (s >= 0.0) {
            double e = exp(-2.0 * s);
            x = ca * cb * (1.0 - e) / (ca + cb * e);
        } else {
            double e = exp(2.0 * s);
            x = ca * cb * (e - 1.0) / (ca * e + cb);
        }
    }
    if (x >= mp[M_XHI]) return mp[M_XHI];
    if (x <= mp[M_XLO]) return mp[M_XLO];
    return x;
}

static double map_to_s(const double *mp, double x)
{
    if (mp[M_KIND] == 0.0) return x;
    x = map_clip(mp, x);
    if (mp[M_KIND] == 1.0) return atanh(x / mp[M_CB]);
    return 0.5 * log(mp[M_CB] * (mp[M_CA] + x) / (mp[M_CA] * (mp[M_CB] - x)));
}

static double map_mu(const double *mp, double x)
{
    if (mp[M_KIND] == 0.0) return 1.0;
    x = map_clip(mp, x);
    return (mp[M_CA] + mp[M_CB]) / (2.0 * (mp[M_CA] + x) * (mp[M_CB] - x));
}

static double map_dx_ds(const double *mp, double x)
{
    if (mp[M_KIND] == 0.0) return 1.0;
    x = map_clip(mp, x);
    return 2.0 * (mp[M_CA] + x) * (mp[M_CB] - x) / (mp[M_CA] + mp[M_CB]);
}

static double map_divided_difference(const double *mp, double s, double z)
{
    if (mp[M_KIND] == 0.0) return 1.0;
    if (fabs(z) < 1e-9) return map_dx_ds(mp, map_to_x(mp, s));
    return (map_to_x(mp, s + z) - map_to_x(mp, s)) / z;
}

static double map_saturate(const double *mp, double alpha, double lam, double knee)
{
    if (mp[M_KIND] == 0.0) return alpha;
    double limit = lam * (alpha >= 0.0 ? mp[M_CB] : mp[M_CA]);
    double a0 = knee * limit;
    double mag = fabs(alpha);
    if (mag <= a0) return alpha;
    double span = limit - a0;
    return copysign(a0 + span * tanh((mag - a0) / span), alpha);
}

/* ---------------------------------------------------------------- the step's parts */
static double minmod(double a, double b)
{
    if (a > 0.0 && b > 0.0) return a < b ? a : b;
    if (a < 0.0 && b < 0.0) return a > b ? a : b;
    return 0.0;
}

/* The barrier's limits on the value: the rate towards each edge of band i the Euler step
   may close, less drift, each one-sided term on the side it points to and uncertainty on
   both, over the value's gain */
static void barrier_limits(const double *c, int i, double rate, double x_i, double drift,
                           const double *terms, double gain_pos, double gain_neg,
                           double uncertainty, double *v_lo, double *v_hi)
{
    double lo = c[C_BAND1_LO + 2 * i], hi = c[C_BAND1_HI + 2 * i];
    double up = rate * (hi - x_i) - drift - uncertainty;
    double down = rate * (lo - x_i) - drift + uncertainty;
    for (int j = 0; j < 6; j++) {
        if (terms[j] > 0.0)
            up -= terms[j];
        else if (terms[j] < 0.0)
            down -= terms[j];
    }
    *v_hi = up / (up >= 0.0 ? gain_pos : gain_neg);
    *v_lo = down / (down >= 0.0 ? gain_pos : gain_neg);
}

static double barrier(const double *c, const double *s, int i, double x_i, double drift,
                      double value, double gain_pos, double gain_neg, double correction,
                      double lead, double lag, double predictor_gap, double u_ref,
                      double gain_error, double uncertainty, double margin_hi,
                      double margin_lo)
{
    const double terms[6] = {correction / c[C_H], lead,      lag, predictor_gap,
                             margin_hi,           -margin_lo}; /* each one-sided */
    double v_lo, v_hi;
    barrier_limits(c, i, c[C_RHO1 + i] * s[S_TRUST1 + i] / c[C_H], x_i, drift, terms, gain_pos,
                   gain_neg, 0.0, &v_lo, &v_hi);
    if (gain_error > 0.0) {
        /* the same condition for every input gain within the spread, at rho_i itself */
        double w_lo, w_hi;
        barrier_limits(c, i, c[C_RHO1 + i] / c[C_H], x_i, drift, terms, gain_pos, gain_neg,
                       uncertainty, &w_lo, &w_hi);
        w_hi = u_ref + (w_hi - u_ref) / (1.0 + (w_hi > u_ref ? gain_error : -gain_error));
        w_lo = u_ref + (w_lo - u_ref) / (1.0 + (w_lo < u_ref ? gain_error : -gain_error));
        if (w_hi < v_hi) v_hi = w_hi;
        if (w_lo > v_lo) v_lo = w_lo;
    }
    if (value > v_hi) value = v_hi;
    if (value < v_lo) value = v_lo;
    return value;
}

/* Python's max(a, b) and min(a, b) of two floats: the first unless the second wins. */
static double py_max(double a, double b) { return b > a ? b : a; }
static double py_min(double a, double b) { return b < a ? b : a; }

/* governor.stoppable_speed: the largest speed that can still stop within d. */
static double stoppable_speed(double a, double d, double spring, double tau)
{
    double b = a * tau;
    return sqrt(py_max(b * b + 2.0 * a * d + spring * d * d, 0.0)) - b;
}

/* Backstepping._envelope: the velocity demand limited to what the pressure band can still
   stop inside the position band after the reaction time tau_b. */
static double envelope(const double *c, double x1, double accel, double v_demand)
{
    double y_lo = c[C_BAND1_LO], y_hi = c[C_BAND1_HI];
    double x3_lo = c[C_BAND3_LO], x3_hi = c[C_BAND3_HI];
    double tau = c[C_TAU_B], k_s = c[C_SPRING];
    double a_up = py_max(-(accel + x3_lo), 1e-9);
    double a_dn = py_max(accel + x3_hi, 1e-9);
    double d_hi = py_max(y_hi - x1, 0.0), d_lo = py_max(x1 - y_lo, 0.0);
    double v_hi = stoppable_speed(a_up, d_hi, k_s, tau);
    double v_lo = -stoppable_speed(a_dn, d_lo, k_s, tau);
    return v_demand < v_lo ? v_lo : (v_demand > v_hi ? v_hi : v_demand);
}

/* governor.soft_clip: the reference jet's position clipped smoothly into [lo, hi] (the
   zone from (1 - zone) e, its tanh's width width e); writes (y*, y*', y*'', y*''') to out
   and returns whether sigma is the identity at y_d. */
static int soft_clip(const double *ref, double lo, double hi, double zone, double width,
                     double *out)
{
    double yd = ref[0], edge, sign;
    if (zone <= 0.0) {
        if (lo <= yd && yd <= hi) {
            out[0] = yd;
            out[1] = ref[1];
            out[2] = ref[2];
            out[3] = ref[3];
            return 1;
        }
        out[0] = yd > hi ? hi : lo;
        out[1] = out[2] = out[3] = 0.0;
        return 0;
    }
    if (yd > hi - zone * hi) {
        edge = hi;
        sign = 1.0;
    } else if (yd < lo - zone * lo) {
        edge = -lo;
        sign = -1.0;
    } else {
        out[0] = yd;
        out[1] = ref[1];
        out[2] = ref[2];
        out[3] = ref[3];
        return 1;
    }
    double a = edge - zone * edge;
    double w = width * edge;
    double t = tanh((sign * yd - a) / w);
    double s1 = 1.0 - t * t;
    double s2 = -2.0 * t * s1 / w;
    double s3 = (4.0 * t * t - 2.0 * s1) * s1 / (w * w);
    double x1 = sign * ref[1], x2 = sign * ref[2], x3 = sign * ref[3];
    out[0] = sign * (a + w * t);
    out[1] = sign * (s1 * x1);
    out[2] = sign * (s2 * x1 * x1 + s1 * x2);
    out[3] = sign * (s3 * x1 * x1 * x1 + 3.0 * s2 * x1 * x2 + s1 * x3);
    return 0;
}

static void governor_step(const double *c, double *s, const double *ref, const double *a_band,
                          double *out)
{
    double k1 = c[C_GOV_K1], k2 = c[C_GOV_K2], k3 = c[C_GOV_K3];
    double d0 = s[S_GD0], d1 = s[S_GD1], d2 = s[S_GD2];
    double r0 = ref[0] + d0, r1 = ref[1] + d1, r2 = ref[2] + d2;
    double y_lo = c[C_GY_LO], y_hi = c[C_GY_HI];
    double yd3 = ref[3];
    double star[4];
    int inside = soft_clip(ref, y_lo, y_hi, c[C_GOV_ZONE], c[C_GOV_WIDTH], star);
    double y_star = star[0], v_ff = star[1], dv_ff = star[2], ddv_ff = star[3];
    double a_lo = a_band[0], a_hi = a_band[1];
    double d_hi = py_max(y_hi - r0, 0.0), d_lo = py_max(r0 - y_lo, 0.0);
    double k_s = c[C_SPRING];
    double v_hi = py_min(c[C_GV_HI], stoppable_speed(-a_lo, d_hi, k_s, 0.0));
    double v_lo = py_max(c[C_GV_LO], -stoppable_speed(a_hi, d_lo, k_s, 0.0));
    double v_cmd = v_ff + k1 * (y_star - r0);
    double dv_cmd = dv_ff + k1 * (v_ff - r1);
    double ddv_cmd = ddv_ff + k1 * (dv_ff - r2);
    int v_sat = !(v_lo <= v_cmd && v_cmd <= v_hi);
    if (v_sat) {
        v_cmd = v_cmd > v_hi ? v_hi : v_lo;
        dv_cmd = ddv_cmd = 0.0;
    }
    double a_cmd = dv_cmd + k2 * (v_cmd - r1);
    double da_cmd = ddv_cmd + k2 * (dv_cmd - r2);
    int a_sat = !(a_lo <= a_cmd && a_cmd <= a_hi);
    if (a_sat) {
        a_cmd = a_cmd > a_hi ? a_hi : a_lo;
        da_cmd = 0.0;
    }
    double j = da_cmd + k3 * (a_cmd - r2);
    int v_band_binds = v_sat && (v_cmd == c[C_GV_LO] || v_cmd == c[C_GV_HI]);
    s[S_ACT1] = !inside;
    s[S_ACT2] = v_band_binds;
    s[S_ACT3] = a_sat || (v_sat && !v_band_binds);
    double h = c[C_GOV_H];
    double dj = j - yd3;
    s[S_GD0] = d0 + h * (d1 + h * (d2 / 2.0 + h * dj / 6.0));
    s[S_GD1] = d1 + h * (d2 + h * dj / 2.0);
    s[S_GD2] = d2 + h * dj;
    out[0] = r0;
    out[1] = r1;
    out[2] = r2;
    out[3] = j;
}

static double ndo_update(const double *c, double *s, int i, double x, double F_mean)
{
    if (s[S_NDO_STARTED] != 0.0) {
        double decay = c[C_NDO_DECAY1 + i];
        double residual = (x - s[S_XPREV1 + i]) / c[C_NDO_H1 + i] - F_mean;
        s[S_EST1 + i] = decay * s[S_EST1 + i] + (1.0 - decay) * residual;
    }
    s[S_XPREV1 + i] = x;
    return s[S_EST1 + i];
}

/* r_hat from the valve-gain estimate's sums (1 before any, and without the estimate) */
static double valve_gain_ratio(const double *c, const double *s)
{
    double prior = c[C_VG_PRIOR];
    if (prior <= 0.0) return 1.0;
    double r = (prior + s[S_VG_SXY]) / (prior + s[S_VG_SXX]);
    return r > c[C_VG_MAX] ? c[C_VG_MAX] : (r < c[C_VG_MIN] ? c[C_VG_MIN] : r);
}

/* ValveGainEstimator.spread_factor: sqrt(W / (W + S)), 0 without the estimate or W */
static double valve_gain_spread_factor(const double *c, const double *s)
{
    double weight = c[C_VG_SPREAD_WEIGHT];
    if (c[C_VG_PRIOR] <= 0.0 || weight <= 0.0) return 0.0;
    return sqrt(weight / (weight + s[S_VG_SXX]));
}

/* One sample into the valve-gain estimate: the increment q = r p + D, third differences */
static void valve_gain_update(const double *c, double *s, double x3, double f3, double f3_prev,
                              double g_now, double g_prev, double u_app)
{
    double q = (x3 - s[S_PREV3]) / c[C_H] - 0.5 * (f3_prev + f3);
    double p = 0.5 * (g_prev + g_now) * u_app;
    if (s[S_VG_N] >= 3.0) {
        double d3q = q - 3.0 * s[S_VG_Q1] + 3.0 * s[S_VG_Q2] - s[S_VG_Q3];
        double d3p = p - 3.0 * s[S_VG_P1] + 3.0 * s[S_VG_P2] - s[S_VG_P3];
        s[S_VG_SXX] += d3p * d3p;
        s[S_VG_SXY] += d3p * d3q;
    } else {
        s[S_VG_N] += 1.0;
    }
    s[S_VG_Q3] = s[S_VG_Q2];
    s[S_VG_Q2] = s[S_VG_Q1];
    s[S_VG_Q1] = q;
    s[S_VG_P3] = s[S_VG_P2];
    s[S_VG_P2] = s[S_VG_P1];
    s[S_VG_P1] = p;
}

double ehss_ctrl_step(const double *c, double *s)
{
    double y = s[S_IN_Y], vel = s[S_IN_V], p_L = s[S_IN_P], *out = s + S_OUT0;
    const double h = c[C_H];
    const double *maps = c + C_MAP0;
    double x[3], f[3], D[3] = {0.0, 0.0, 0.0};
    double ref[4] = {s[S_IN_R0], s[S_IN_R1], s[S_IN_R2], s[S_IN_R3]};
    double x1 = y, x2 = vel, x3 = c[C_P_TO_X3] * p_L;
    double f2 = f2_of(c, x1, x2);
    double f3 = f3_of(c, x2, x3);
    /* how far the pressure's last one-sample prediction (made at every constrained step)
       missed: the barrier's correction */
    const int had_prev = s[S_HAS_PREV] != 0.0;
    const double x3_pred_last = s[S_X3_PRED];
    double x3_error = had_prev ? x3 - x3_pred_last : 0.0;

    int estimate = c[C_VG_PRIOR] > 0.0;
    double g_now = 0.0, g_prev = 0.0, f3_prev = 0.0, u_app = 0.0;
    if (had_prev && (c[C_USE_NDO] != 0.0 || estimate)) {
        u_app = c[C_SAMPLE_DELAY] != 0.0 ? s[S_U2] : s[S_U1];
        g_now = g3_of(c, x3, u_app);
        g_prev = g3_of(c, s[S_PREV3], u_app);
        f3_prev = f3_of(c, s[S_PREV2], s[S_PREV3]);
        if (estimate) valve_gain_update(c, s, x3, f3, f3_prev, g_now, g_prev, u_app);
    }
    double r_hat = valve_gain_ratio(c, s);
    /* the input gain the law divides by, over the nominal: 1.0 exactly inside the band */
    double r_edge = r_hat > c[C_VG_HI] ? c[C_VG_HI] : (r_hat < c[C_VG_LO] ? c[C_VG_LO] : r_hat);
    double r = r_hat / r_edge;
    /* the lag mode: r_hat this low is a lag the model lacks, not a low gain (latched) */
    if (c[C_LAG_DETECT] > 0.0) { /* 0 without the estimate */
        /* latched from 0 only: the lag bank's mode 2 stays */
        if (r_hat < c[C_LAG_DETECT] && s[S_MODE] == 0.0) s[S_MODE] = 1.0;
        if (s[S_MODE] != 0.0) r = 1.0;
    }
    double ru_app = r * u_app;
    if (c[C_USE_NDO] != 0.0) {
        double mean_1 = 0.0, mean_2 = 0.0, mean_3 = 0.0;
        if (had_prev) {
            double p0 = s[S_PREV1], p1 = s[S_PREV2], p2 = s[S_PREV3];
            mean_1 = 0.5 * (p1 + x2);
            mean_2 = 0.5 * (p2 + f2_of(c, p0, p1) + x3 + f2);
            mean_3 = 0.5 * (f3_prev + g_prev * ru_app + f3 + g_now * ru_app);
        }
        D[0] = ndo_update(c, s, 0, x1, mean_1);
        D[1] = ndo_update(c, s, 1, x2, mean_2);
        D[2] = ndo_update(c, s, 2, x3, mean_3);
        s[S_NDO_STARTED] = 1.0;
    }
    s[S_PREV1] = x1;
    s[S_PREV2] = x2;
    s[S_PREV3] = x3;
    s[S_HAS_PREV] = 1.0;

    int constrained = c[C_CONSTRAINED] != 0.0;
    if (constrained && !(s[S_TRUST1] == 1.0 && s[S_TRUST2] == 1.0 && s[S_TRUST3] == 1.0)) {
        double elapsed = s[S_SAMPLES] * h;
        s[S_SAMPLES] += 1.0;
        for (int i = 0; i < 3; i++) {
            double kap = c[C_KAPPA1 + i];
            s[S_TRUST1 + i] = kap > 0 ? -expm1(-kap * elapsed / 2.0) : 1.0;
        }
    }
    if (c[C_HAS_GOV] != 0.0) {
        if (s[S_GSTARTED] == 0.0) {
            s[S_GD0] = x1 - ref[0];
            s[S_GD1] = x2 - ref[1];
            s[S_GD2] = x3 + f2 + D[1] - ref[2];
            s[S_GSTARTED] = 1.0;
        }
        double r0 = ref[0] + s[S_GD0], r1 = ref[1] + s[S_GD1];
        double accel = f2_of(c, r0, r1) + D[1];
        double a_band[2] = {accel - c[C_GP_LO], accel + c[C_GP_HI]};
        double governed[4];
        governor_step(c, s, ref, a_band, governed);
        for (int i = 0; i < 4; i++) ref[i] = governed[i];
    }
    double predictor_gap = 0.0; /* the pressure barrier's margin for the delay predictor */
    if (c[C_SAMPLE_DELAY] != 0.0) {
        x[0] = x1;
        x[1] = x2;
        x[2] = x3;
        /* Dhat_3 holds the gain's error at u_app: the change since then acts with r_hat;
           the prediction with r g_3 throughout stays as the pressure barrier's margin */
        double u_next = s[S_U1];
        if (c[C_PREDICT_CHANGE] != 0.0 && u_app != u_next && r_hat < r && r < 1.0) {
            double other[3] = {x1, x2, x3};
            predict(c, x, r * u_next + (r_hat - r) * (u_next - u_app), D, h);
            predict(c, other, r * u_next, D, h);
            predictor_gap = other[2] - x[2];
        } else {
            predict(c, x, r * u_next, D, h);
        }
        x1 = x[0];
        x2 = x[1];
        x3 = x[2];
        if (constrained) s[S_X3_PRED] = x3;
        double r0 = ref[0], d1 = ref[1], d2 = ref[2], d3 = ref[3];
        ref[0] = r0 + h * (d1 + h * (d2 / 2.0 + h * d3 / 6.0));
        ref[1] = d1 + h * (d2 + h * d3 / 2.0);
        ref[2] = d2 + h * d3;
        f2 = f2_of(c, x1, x2);
        f3 = f3_of(c, x2, x3);
    }
    x[0] = x1;
    x[1] = x2;
    x[2] = x3;
    f[0] = 0.0;
    f[1] = f2;
    f[2] = f3;
    double k[3] = {c[C_K1], c[C_K2], c[C_K3]};
    if (s[S_MODE] != 0.0) { /* the lag mode's step gains (the lag bank's when it commands) */
        k[0] = c[C_LAG_K1];
        k[1] = c[C_LAG_K2];
        k[2] = c[C_LAG_K3];
    }
    int use_nn = c[C_USE_NN] != 0.0;
    double phis[3] = {0.0, 0.0, 0.0};
    if (use_nn) {
        const double inputs[3] = {x1 / c[C_SCALE1], x2 / c[C_SCALE2], x3 / c[C_SCALE3]};
        double total = 1.0, kr = c[C_RBF_K];
        int n = (int)c[C_N_CENTRES];
        for (int d = 0; d < 3; d++) {
            double acc = 0.0, xd = inputs[d];
            for (int j = 0; j < n; j++) {
                double cj = c[C_CENTRES + j];
                acc += exp(-kr * (xd - cj) * (xd - cj));
            }
            total *= acc;
            phis[d] = total;
        }
    }
    double target = map_to_s(maps, ref[0]);
    /* ds_d/dt, then q2_1, q2_2 (with ff_reference step 1 feeds forward r' itself) */
    double d_target = c[C_FF_REFERENCE] != 0.0 ? 0.0 : map_mu(maps, ref[0]) * ref[1];
    double z[3], alpha[3], mus[3], betas[2], q1s[2], q2s[2], filter_in[2];
    for (int i = 0; i < 3; i++) {
        const double *mp = maps + MAP_SIZE * i;
        double mu = map_mu(mp, x[i]);
        double z_i = map_to_s(mp, x[i]) - target;
        double h_i = map_divided_difference(mp, target, z_i);
        /* step 1's feed-forward: r' itself (ff_reference), or ds_d/dt / mu(y) */
        double ff = (i == 0 && c[C_FF_REFERENCE] != 0.0) ? ref[1] : d_target / mu;
        double a = -f[i] - D[i] + ff - k[i] * h_i * z_i;
        if (i) a -= c[C_COUPLING] * mus[i - 1] * h_i * z[i - 1] / mu;
        if (use_nn) {
            /* MLPAdaptiveLaw.term */
            double w = s[S_TH1 + i] * phis[i] / c[C_LAW_DEN1 + i];
            double gain = mu * mu * w;
            double cap = c[C_NN_CAP];
            a -= gain > cap ? cap * z_i / mu : mu * z_i * w;
        }
        z[i] = z_i;
        mus[i] = mu;
        if (i < 2) {
            alpha[i] = a;
            const double *nxt = maps + MAP_SIZE * (i + 1);
            double a_sat = map_saturate(nxt, a, c[C_LAM1 + i], c[C_KNEE]);
            if (c[C_RHO1 + i] != 0.0)
                a_sat = barrier(c, s, i, x[i], f[i] + D[i], a_sat, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                0.0, 0.0, 0.0, 0.0);
            if (i == 0 && c[C_TAU_B] >= 0.0) a_sat = envelope(c, x1, f2 + D[1], a_sat);
            double beta = map_to_s(nxt, a_sat);
            double *q1 = s + (i ? S_F2_Q1 : S_F1_Q1);
            double *r2 = s + (i ? S_F2_R2 : S_F1_R2);
            double *started = s + (i ? S_F2_STARTED : S_F1_STARTED);
            /* step 1's filter runs on beta_1, step 2's on the pressure demand in x3 */
            double in = i ? a_sat : beta;
            if (*started == 0.0) {
                *q1 = in;
                *r2 = 0.0;
                *started = 1.0;
            }
            betas[i] = beta;
            filter_in[i] = in;
            if (i == 0) {
                q1s[0] = *q1;
                q2s[0] = *r2 / c[C_F1_RAMP];
            } else {
                q1s[1] = map_to_s(nxt, *q1);
                q2s[1] = *r2 / c[C_F2_RAMP] * map_mu(nxt, *q1);
            }
            target = beta;
            d_target = q2s[i];
        } else {
            alpha[i] = a / (r * g3_of(c, x3, a));
        }
    }
    double u;
    if (constrained) {
        const double *m3 = maps + MAP_SIZE * 3;
        u = map_saturate(m3, alpha[2], c[C_LAM3], c[C_KNEE]);
        /* g3 for each sign of u: the barrier's gains and the Euler prediction's */
        double g_pos = r * g3_of(c, x3, 1.0), g_neg = r * g3_of(c, x3, -1.0);
        if (c[C_RHO3] != 0.0) {
            /* the one-sided second-order term: -th1 v moves x3's drift within the sample */
            double accel = x3 + f2 + D[1];
            double lead_full = -c[C_LEAD] * accel;
            double lead = lead_full;
            double one_sample = -c[C_LEAD_SHARE] * accel; /* without the delay's share */
            /* its one-sample share, signed on both sides, trusted as far as the band is
               wide against G, the band's share one volt moves x3 in a sample */
            double signed_share = 0.0;
            if (c[C_LEAD_TRUST] > 0.0) {
                signed_share = one_sample;
                double G = (signed_share > 0.0 ? g_neg / -c[C_BAND3_LO] : g_pos / c[C_BAND3_HI])
                           * h;
                double q = G / c[C_LEAD_TRUST];
                signed_share /= 1.0 + q * q;
                lead -= signed_share;
            }
            /* under a delay, x3's move over the last sample (this sample's prediction
               against the last one's) over move_scale, at most 1 (1 with move_scale 0): it
               weighs the lead's delay share and the miss margin; a hold keeps its band */
            double move = 1.0;
            if (c[C_MOVE_SCALE] > 0.0 && c[C_SAMPLE_DELAY] != 0.0) {
                move = 0.0;
                if (had_prev) {
                    move = fabs(x3 - x3_pred_last) / c[C_MOVE_SCALE];
                    if (move > 1.0) move = 1.0;
                }
                lead -= (lead_full - one_sample) * (1.0 - move);
            }
            /* the NDO's lag behind a ramping disturbance: Dhat_3's change, minmod of the
               last two samples */
            double lag = c[C_NDO_LAG] * minmod(D[2] - s[S_D3_LAST], s[S_D3_STEP]);
            double drift = f3 + D[2] + signed_share;
            /* the input gain's error the NDO has not seen: each change of the command
               since u_app moves x3 by up to gain_error of its nominal effect */
            double gain_error = 0.0, uncertainty = 0.0;
            if (estimate && c[C_VG_SPREAD] > 0.0 && had_prev) {
                gain_error = c[C_VG_SPREAD] * valve_gain_spread_factor(c, s);
                if (c[C_SAMPLE_DELAY] != 0.0) { /* u_next's change: over this sample */
                    double u_next = s[S_U1];
                    double g_next = u_next >= 0.0 ? g_pos : g_neg;
                    uncertainty = gain_error * fabs(g_next * (u_next - u_app));
                }
            }
            /* the miss margin: under a delay, in a swing, the predictor's miss reverses; each
               edge held a further miss_margin times the larger of the last two misses that
               point away from it, weighted by x3's move as the lead's delay share */
            double margin_hi = 0.0, margin_lo = 0.0;
            if (c[C_MISS_MARGIN] > 0.0 && c[C_SAMPLE_DELAY] != 0.0 && had_prev) {
                double last = s[S_X3_ERROR_LAST];
                double over = py_max(py_max(-last, -x3_error), 0.0);
                double under = py_max(py_max(last, x3_error), 0.0);
                margin_hi = c[C_MISS_MARGIN] * over / h * move;
                margin_lo = c[C_MISS_MARGIN] * under / h * move;
            }
            /* in the lag mode the correction is the minmod of the last two misses (the
               Python step's comment) */
            double correction = x3_error;
            if (s[S_MODE] != 0.0)
                correction = minmod(x3_error, s[S_X3_ERROR_LAST]);
            u = barrier(c, s, 2, x3, drift, u, g_pos, g_neg, correction, lead, lag, predictor_gap / h,
                        u_app, gain_error, uncertainty, margin_hi, margin_lo);
            double lam_u = c[C_LAM3], lo = -lam_u * m3[M_CA], hi = lam_u * m3[M_CB];
            u = u > hi ? hi : (u < lo ? lo : u);
        }
        if (c[C_SAMPLE_DELAY] == 0.0) /* u acts now: the barrier's own (Euler) prediction */
            s[S_X3_PRED] = x3 + h * (f3 + D[2] + (u >= 0.0 ? g_pos : g_neg) * u);
    } else {
        double lo = c[C_U_LO], hi = c[C_U_HI];
        u = alpha[2] > hi ? hi : (alpha[2] < lo ? lo : alpha[2]);
    }

    /* Advance the dynamic parts to the next sample (inputs held). */
    if (use_nn) {
        for (int i = 0; i < 3; i++) {
            double r = pow(mus[i] * z[i], 2.0) * phis[i] / c[C_LAW_DEN1 + i];
            s[S_TH1 + i] = c[C_LAW_DECAY1 + i] * s[S_TH1 + i] + c[C_LAW_GAIN1 + i] * r;
        }
    }
    for (int i = 0; i < 2; i++) {
        const double *p = c + (i ? C_F2_P0 : C_F1_P0);
        double *q1 = s + (i ? S_F2_Q1 : S_F1_Q1);
        double *r2 = s + (i ? S_F2_R2 : S_F1_R2);
        double old_q1 = *q1, old_r2 = *r2, in = filter_in[i];
        *q1 = p[0] * old_q1 + p[1] * old_r2 + p[4] * in;
        *r2 = p[2] * old_q1 + p[3] * old_r2 + p[5] * in;
    }
    s[S_U2] = s[S_U1];
    s[S_U1] = u;
    int at = (int)s[S_RING_AT];
    s[S_RING0 + at] = u;
    s[S_RING_AT] = (double)(at + 1 == LAG_RING ? 0 : at + 1);
    if (constrained) {
        s[S_D3_STEP] = D[2] - s[S_D3_LAST];
        s[S_D3_LAST] = D[2];
        s[S_X3_ERROR_LAST] = x3_error;
        double lam_u = c[C_LAM3];
        s[S_NEEDS_U] = !(lam_u * c[C_U_LO] <= alpha[2] && alpha[2] <= lam_u * c[C_U_HI]);
    }
    double w1 = c[C_W1], w2 = c[C_W2], w3 = c[C_W3];
    out[0] = w1 * z[0];
    out[1] = w2 * z[1];
    out[2] = w3 * z[2];
    out[3] = alpha[0];
    out[4] = alpha[1];
    out[5] = alpha[2];
    out[6] = w2 * betas[0];
    out[7] = w3 * betas[1];
    out[8] = w2 * q1s[0];
    out[9] = w2 * q2s[0];
    out[10] = w3 * q1s[1];
    out[11] = w3 * q2s[1];
    out[12] = D[0];
    out[13] = D[1];
    out[14] = D[2];
    out[15] = s[S_TH1];
    out[16] = s[S_TH2];
    out[17] = s[S_TH3];
    out[18] = r_hat;
    out[19] = s[S_MODE];
    s[S_OUT_U] = u;
    return u;
}
