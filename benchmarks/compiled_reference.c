/* A compiled reference for the engine's speed: the paper's spring (eqn:nonlin_spring) under the
 * event-triggered control of eqn:xt_trig / eqn:trig_con, simulated with the engine's algorithm
 * (etverify/engine/_lane.py, _events.py), one plain C loop per trajectory, OpenMP over them.
 *
 * Per trajectory, each iteration integrates one RK4 step from the current point and is one of
 * (as in _lane_body):
 *   STEP    a full step h (clipped to the horizon); a hit (c >= 0 at its end) starts REFINE on
 *           [0, h]; else, unless the step is surely quiet (the Bernstein test of the engine's
 *           fast path), if the Hermite cubics of (h1, h2, s) suggest c >= 0 inside the step,
 *           PROBE the suspected point; else accept the step.
 *   REFINE  one trial on the bracket [lo, hi] (Newton aimed tol/4 past the root, else Illinois
 *           regula falsi, bisection after two iterations that did not halve the bracket; the
 *           first trial aimed from the root of the step's Hermite cubic of c), re-integrating
 *           from the step's start, until hi - lo <= tol: the point is placed at hi.
 *   PROBE   integrate to the suspected point: c >= 0 there starts REFINE on [0, probe], else
 *           the stored full step is accepted.
 *   RESTART a zero step after a located point: the step-start values with the new control.
 * With step_end_only the loop is the plain one instead: full steps, no probe, and a step
 * whose end has c >= 0 is an event at that end (no REFINE): a speed floor that misses
 * windows inside a step and places events up to h late.
 * The event function is c = max(min(h1, h2), s) with h1 = L_i^T |xi(t_i) - xi| - sigma
 * alpha3(m) / beta(m), m = max(||xt||, r/2) (eqn:trig_con; +FAR before t_0), h2 = ||xt|| - r (the r-ball)
 * and s Case II's switching function (-1 in Case I). At a located point the input switches
 * (s >= 0), then an event fires if min(h1, h2) >= 0, with L_i = min(L_{i-1}, L(||xt(t_i)||))
 * (Remark rem:Li; L_0 = L(||xt(t_0)||)) or L_i = L_0, and u = gamma(xi(t_i)) (eqn:u); u = 0
 * before t_0.
 *
 * The arithmetic follows the engine's JAX expressions operation by operation (the order of the
 * sums, the derivative rules jax.jvp applies), so that the two round alike wherever they can.
 * Build: cc -O3 -fopenmp -ffp-contract=off -shared -fPIC (benchmarks/compiled_reference.py).
 */
#include <math.h>
#include <stddef.h>
#ifdef _OPENMP
#include <omp.h>
#endif

enum { STEP = 0, REFINE = 1, PROBE = 2, DONE = 3, RESTART = 4 };
enum { FLAG_OVERFLOW = 1, FLAG_DIVERGED = 2, FLAG_TRUNCATED = 4 };
#define FAR 1e30
#define QUANTUM 0.1

/* Parameters, in the order of PARAM_NAMES in compiled_reference.py. */
typedef struct {
    double sigma, r, k1, k2, d1, lam_min, lam_max, a, pb_norm;
    double step, event_tol, horizon, divergence_bound;
    double case2, adaptive, interpolant_check, max_events;
    double r1, p00, p01, p10, p11;  /* the ultimate bound r1 and V's matrix P */
    double step_end_only;  /* 1: the plain loop (no probe, an event at the end of its step) */
} Params;

/* Per-trajectory statistics, as the engine's Rollout has them (etverify/engine/_config.py). */
enum { ST_T_ENTRY, ST_T_ENTRY_R1, ST_EVENTS_BEFORE_ENTRY, ST_DECREASE_MAX, ST_T_DECREASE_MAX,
       N_STATS };

/* xi = [x - xd; xd; v] and its rate along y' = f. */
static void xi_of(const Params *p, const double *y, double mode, double *xi) {
    xi[0] = y[0] - y[2];
    xi[1] = y[1] - y[3];
    xi[2] = y[2];
    xi[3] = y[3];
    xi[4] = p->case2 != 0.0 ? QUANTUM * mode : y[4];
}

/* The closed loop y' (etverify/problem/spring.py; y = [x; xd; w]). */
static void rhs(const Params *p, const double *y, double u, double mode, double *f) {
    double x0 = y[0], x1 = y[1];
    double v = p->case2 != 0.0 ? QUANTUM * mode : y[4];
    f[0] = ((0.0 * x0 + 1.0 * x1) + 0.0 * x0) + 0.0 * u;
    f[1] = ((0.0 * x0 + -1.0 * x1) + -(x0 * (x0 * x0))) + 1.0 * u;
    f[2] = y[3];
    f[3] = v;
    f[4] = y[5];
    f[5] = -y[4];
}

/* gamma(xi) = K xt + v + (xt1 + xd1)^3 + xd2 (eqn:u). */
static double controller(const Params *p, const double *xi) {
    double z = xi[0] + xi[2];
    return (((p->k1 * xi[0] + p->k2 * xi[1]) + xi[4]) + z * (z * z)) + xi[3];
}

/* The claimed L(R) of eqn:lip_gamma, mu(R) = alpha1^{-1}(alpha2(R)). */
static void lipschitz(const Params *p, double R, double *L) {
    double mu = sqrt((p->lam_max * (R * R)) / p->lam_min);
    double md = mu + p->d1;
    double cubic = 3.0 * (md * md);
    L[0] = cubic + fabs(p->k1);
    L[1] = fabs(p->k2) * 1.0;
    L[2] = cubic;
    L[3] = 1.0;
    L[4] = 1.0;
}

static double norm_xt(const double *xi) { return sqrt(xi[0] * xi[0] + xi[1] * xi[1]); }

/* (h1, h2, s) at y and, if f is given, their time derivatives along f (jax.jvp's rules). */
static void components(const Params *p, const double *y, double mode, int started,
                       const double *xi_hold, const double *L, const double *f, double *c,
                       double *dc) {
    double xi[5], dxi[5];
    xi_of(p, y, mode, xi);
    double s = norm_xt(xi);
    double r = p->r, s_floor = 0.5 * p->r;  /* the threshold's floor (StaticTrigger.value) */
    double m = s > s_floor ? s : s_floor;
    double num = p->sigma * (p->a * (m * m));
    double beta = (2.0 * p->pb_norm) * m;
    double thr = num / beta;
    c[0] = FAR;
    if (started) {
        double acc = 0.0;
        for (int k = 0; k < 5; k++) acc = (k == 0 ? 0.0 : acc) + L[k] * fabs(xi_hold[k] - xi[k]);
        c[0] = acc - thr;
    }
    c[1] = s - r;
    double upper = (mode + 0.5) * QUANTUM, lower = (mode - 0.5) * QUANTUM;
    double sa = y[4] - upper, sb = lower - y[4];
    c[2] = p->case2 != 0.0 ? (sa >= sb ? sa : sb) : -1.0;
    if (f == NULL) return;
    dxi[0] = f[0] - f[2];
    dxi[1] = f[1] - f[3];
    dxi[2] = f[2];
    dxi[3] = f[3];
    dxi[4] = p->case2 != 0.0 ? 0.0 : f[4];
    double dq = (dxi[0] * xi[0] + xi[0] * dxi[0]) + (dxi[1] * xi[1] + xi[1] * dxi[1]);
    double ds = dq * (0.5 / s);
    double dm = ds * (s > s_floor ? 1.0 : (s == s_floor ? 0.5 : 0.0));  /* max's balanced rule */
    double dnum = p->sigma * (p->a * (dm * (2.0 * m)));
    double dbeta = (2.0 * p->pb_norm) * dm;
    double dthr = dnum / beta + (-dbeta * num) * (1.0 / (beta * beta));
    dc[0] = 0.0;
    if (started) {
        double acc = 0.0;
        for (int k = 0; k < 5; k++) {
            double z = xi_hold[k] - xi[k];
            double g = -dxi[k];
            acc = (k == 0 ? 0.0 : acc) + L[k] * (z >= 0.0 ? g : -g);
        }
        dc[0] = acc - dthr;
    }
    dc[1] = ds;
    double wa = sa > sb ? 1.0 : (sa == sb ? 0.5 : 0.0);
    double wb = sb > sa ? 1.0 : (sa == sb ? 0.5 : 0.0);
    dc[2] = p->case2 != 0.0 ? f[4] * wa + -f[4] * wb : 0.0;
}

static double dmin(double a, double b) { return (a != a || b != b) ? NAN : (a < b ? a : b); }
static double dmax(double a, double b) { return (a != a || b != b) ? NAN : (a > b ? a : b); }
static double clip(double x, double lo, double hi) { return dmin(dmax(x, lo), hi); }

/* c = max(min(h1, h2), s) and its rate along its active branch (_event_value, _event_rate). */
static double event_value(const double *c) { return dmax(dmin(c[0], c[1]), c[2]); }

static double event_rate(const double *c, const double *dc) {
    double m = dmin(c[0], c[1]);
    double dm = c[0] <= c[1] ? dc[0] : dc[1];
    return c[2] >= m ? dc[2] : dm;
}

/* The cubic Hermite interpolant of each component over a step, as ((a t + b) t + m0) t + c0. */
static void hermite_cubic(const double *c0, const double *d0, const double *c1, const double *d1,
                          double tau, double *a, double *b, double *m0) {
    for (int j = 0; j < 3; j++) {
        double n0 = tau * d0[j], n1 = tau * d1[j];
        a[j] = (2.0 * (c0[j] - c1[j]) + n0) + n1;
        b[j] = (3.0 * (c1[j] - c0[j]) - 2.0 * n0) - n1;
        m0[j] = n0;
    }
}

static double cubic_newton(double a, double b, double m0, double c0, double theta, int steps) {
    for (int i = 0; i < steps; i++) {
        double pv = ((a * theta + b) * theta + m0) * theta + c0;
        double dp = (3.0 * a * theta + 2.0 * b) * theta + m0;
        theta = clip(theta - pv / (dp == 0.0 ? 1.0 : dp), 0.0, 1.0);
    }
    return theta;
}

/* Where the Hermite interpolant of c first reaches 0 over a step with c >= 0 at its end, as a
 * fraction of the step (_hermite_root). */
static double hermite_root(const double *c0, const double *d0, const double *c1,
                           const double *d1, double tau) {
    double a[3], b[3], m0[3], cr[3];
    hermite_cubic(c0, d0, c1, d1, tau, a, b, m0);
    for (int j = 0; j < 3; j++) {
        int rises = (c0[j] < 0.0) && (c1[j] >= 0.0);
        double th = cubic_newton(a[j], b[j], m0[j], c0[j],
                                 rises ? c0[j] / (c0[j] - c1[j]) : 0.5, 3);
        cr[j] = c0[j] >= 0.0 ? 0.0 : (rises ? th : 1.0);
    }
    return clip(dmin(dmax(cr[0], cr[1]), cr[2]), 0.0, 1.0);
}

/* The in-step probe (_hermite_suspect): 1 if the interpolants suggest c >= 0 at a candidate
 * point, with *theta the candidate of largest interpolated c. */
static int hermite_suspect(const double *c0, const double *d0, const double *c1,
                           const double *d1, double tau, double *theta) {
    double a[3], b[3], m0[3], th[8], lo[2], hi[2];
    hermite_cubic(c0, d0, c1, d1, tau, a, b, m0);
    for (int j = 0; j < 3; j++) {
        double disc = b[j] * b[j] - 3.0 * a[j] * m0[j];
        double sq = sqrt(dmax(disc, 0.0));
        int small = fabs(a[j]) < 1e-300;
        double a_safe = small ? 1.0 : a[j];
        double r1 = small ? -m0[j] / (b[j] == 0.0 ? 1.0 : 2.0 * b[j])
                          : (-b[j] + sq) / (3.0 * a_safe);
        double r2 = small ? 0.5 : (-b[j] - sq) / (3.0 * a_safe);
        int ok = disc >= 0.0;
        th[j] = (ok && r1 > 0.0 && r1 < 1.0) ? r1 : 0.5;
        th[3 + j] = (ok && r2 > 0.0 && r2 < 1.0) ? r2 : 0.5;
    }
    for (int j = 0; j < 2; j++) {
        double p_end = ((a[j] + b[j]) + m0[j]) + c0[j];
        int change = (c0[j] < 0.0) != (p_end < 0.0);
        double root = cubic_newton(a[j], b[j], m0[j], c0[j],
                                   change ? c0[j] / (c0[j] - p_end) : 0.5, 2);
        lo[j] = c0[j] >= 0.0 ? 0.0 : (p_end >= 0.0 ? root : 1.0);
        hi[j] = c0[j] >= 0.0 ? (p_end >= 0.0 ? 1.0 : root) : 1.0;
    }
    th[6] = clip(0.5 * (dmax(lo[0], lo[1]) + dmin(hi[0], hi[1])), 1e-6, 1.0 - 1e-6);
    th[7] = 0.5;
    double best_val = 0.0, best_th = 0.5;
    for (int i = 0; i < 8; i++) {
        double v[3];
        for (int j = 0; j < 3; j++) v[j] = ((a[j] * th[i] + b[j]) * th[i] + m0[j]) * th[i] + c0[j];
        double cv = dmax(dmin(v[0], v[1]), v[2]);
        /* argmax: the first maximum, a NaN counting as the maximum */
        if (i == 0 || (best_val == best_val && (cv > best_val || cv != cv))) {
            best_val = cv;
            best_th = th[i];
        }
    }
    *theta = best_th;
    return best_val >= 0.0;
}

/* True where no candidate point of hermite_suspect can have c >= 0 and the step has no hit
 * (_surely_quiet of etverify/engine/_schedule.py: a cubic lies below its Bernstein control
 * points). The engine takes such a step as a plain step without the probe test; so does this
 * loop, so that both decide alike even where rounding would make the two tests disagree. */
static int surely_quiet(const double *c0, const double *d0, const double *c1, const double *d1,
                        double tau) {
    double top[3];
    for (int j = 0; j < 3; j++) {
        double m0 = tau * d0[j], m1 = tau * d1[j];
        double t = dmax(dmax(c0[j], c1[j]), dmax(c0[j] + m0 / 3.0, c1[j] - m1 / 3.0));
        top[j] = t + 1e-12 * (((fabs(c0[j]) + fabs(c1[j])) + fabs(m0)) + fabs(m1));
    }
    return dmax(dmin(top[0], top[1]), top[2]) < 0.0;
}

static void rk4(const Params *p, const double *y, double tau, const double *k1, double u,
                double mode, double *out) {
    double k2[6], k3[6], k4[6], tmp[6];
    for (int i = 0; i < 6; i++) tmp[i] = y[i] + (0.5 * tau) * k1[i];
    rhs(p, tmp, u, mode, k2);
    for (int i = 0; i < 6; i++) tmp[i] = y[i] + (0.5 * tau) * k2[i];
    rhs(p, tmp, u, mode, k3);
    for (int i = 0; i < 6; i++) tmp[i] = y[i] + tau * k3[i];
    rhs(p, tmp, u, mode, k4);
    for (int i = 0; i < 6; i++)
        out[i] = y[i] + (tau / 6.0) * ((k1[i] + 2.0 * (k2[i] + k3[i])) + k4[i]);
}

typedef struct {
    double t, y[6], mode, xi_hold[5], u_hold, L[5];
    int started, status, n_events, overflow;
    double *events;
    long n_events_cap;
    int entered, entered_r1, events_before_entry;
    double t_entry, t_entry_r1, decrease_max, t_decrease_max;
} Lane;

static double norm_xt_of_y(const double *y) {
    double a = y[0] - y[2], b = y[1] - y[3];
    return sqrt(a * a + b * b);
}

/* First entries into the r- and r1-balls, by linear interpolation of ||xt|| (_record_entry). */
static void record_entry(const Params *p, Lane *ln, double t_old, double s_old, double t_new,
                         double s_new) {
    double radius[2] = {p->r, p->r1};
    for (int k = 0; k < 2; k++) {
        int *entered = k == 0 ? &ln->entered : &ln->entered_r1;
        double *t_entry = k == 0 ? &ln->t_entry : &ln->t_entry_r1;
        if (*entered || !(s_new < radius[k])) continue;
        double frac = s_old > s_new ? (s_old - radius[k]) / (s_old - s_new) : 0.0;
        *t_entry = t_old + clip(frac, 0.0, 1.0) * (t_new - t_old);
        *entered = 1;
        if (k == 0) ln->events_before_entry = ln->n_events;
    }
}

/* Vdot + (1 - sigma) alpha3(||xt||) at y with y' = f (the engine's decrease margin,
 * eqn:Vdot_neg holds where it is <= 0); V = xt^T P xt. */
static double decrease(const Params *p, const double *y, const double *f) {
    double x0 = y[0] - y[2], x1 = y[1] - y[3];
    double d0 = f[0] - f[2], d1 = f[1] - f[3];
    double g0 = (p->p00 * x0 + p->p01 * x1) + (x0 * p->p00 + x1 * p->p10);
    double g1 = (p->p10 * x0 + p->p11 * x1) + (x0 * p->p01 + x1 * p->p11);
    double s = sqrt(x0 * x0 + x1 * x1);
    return (g0 * d0 + g1 * d1) + (1.0 - p->sigma) * (p->a * (s * s));
}

/* At a located point: switch the input if due, then fire an event if the trigger holds (_land). */
static void land(const Params *p, Lane *ln, double t_new, const double *y_new, int check_switch) {
    double c[3], xi[5], L_here[5];
    if (check_switch && p->case2 != 0.0) {
        components(p, y_new, ln->mode, ln->started, ln->xi_hold, ln->L, NULL, c, NULL);
        if (c[2] >= 0.0)
            ln->mode = y_new[4] >= (ln->mode + 0.5) * QUANTUM ? ln->mode + 1.0 : ln->mode - 1.0;
    }
    components(p, y_new, ln->mode, ln->started, ln->xi_hold, ln->L, NULL, c, NULL);
    int fire = dmin(c[0], c[1]) >= 0.0;
    ln->t = t_new;
    for (int i = 0; i < 6; i++) ln->y[i] = y_new[i];
    if (!fire) return;
    if (ln->n_events >= ln->n_events_cap) {
        ln->overflow = 1;
        return;
    }
    xi_of(p, y_new, ln->mode, xi);
    lipschitz(p, norm_xt(xi), L_here);
    for (int k = 0; k < 5; k++) {
        double keep = (p->adaptive != 0.0) ? dmin(ln->L[k], L_here[k]) : ln->L[k];
        ln->L[k] = ln->started ? keep : L_here[k];
        ln->xi_hold[k] = xi[k];
    }
    ln->u_hold = controller(p, xi);
    ln->started = 1;
    if (ln->events != NULL) ln->events[ln->n_events] = t_new;
    ln->n_events += 1;
}

/* One trajectory from y0 (with the exogenous mode mode0) to the horizon. */
static void run_lane(const Params *p, const double *y0, double mode0, double *events,
                     int *n_events, double *t_end, int *flags, long *n_iter_out,
                     long *n_probes_out, double *stats) {
    const double h = p->step, tol = p->event_tol, horizon = p->horizon;
    Lane ln = {0};
    ln.mode = mode0;
    ln.events = events;
    ln.n_events_cap = (long)p->max_events;
    ln.t_entry = ln.t_entry_r1 = ln.t_decrease_max = NAN;
    ln.decrease_max = -INFINITY;
    double zero6[6] = {0};
    double s0 = norm_xt_of_y(y0);
    record_entry(p, &ln, 0.0, s0, 0.0, s0);
    land(p, &ln, 0.0, y0, 0);  /* t_0 = 0 if ||xt(0)|| >= r */
    ln.status = RESTART;
    double lo = 0, hi = 0, c_lo = 0, c_hi = 0, width_ref = 0, tau_last = 0, c_last = 0;
    double d_last = 0, tau_full = 0, tau_probe = 0;
    int side = 0, stall = 0, diverged = 0;
    double k1[6], comp0[3] = {0}, dcomp0[3] = {0}, y_hi[6], y_full[6];
    for (int i = 0; i < 6; i++) k1[i] = zero6[i], y_hi[i] = y0[i], y_full[i] = y0[i];
    long cap = 2 * (long)ceil(horizon / h) + 80 * (long)p->max_events + 100;
    long n_iter = 0, n_probes = 0;
    while (ln.status != DONE && n_iter < cap) {
        int st = ln.status;
        double tau;
        if (st == STEP) {
            tau = dmin(h, horizon - ln.t);
        } else if (st == REFINE) {
            double mid = 0.5 * (lo + hi);
            double falsi = hi - c_hi * (hi - lo) / (c_hi - c_lo);
            int bisect = stall >= 2;
            double newton = (tau_last - c_last / d_last)
                            + (c_last >= 0.0 ? -0.25 * tol : 0.25 * tol);
            int newton_ok = isfinite(newton) && newton > lo && newton < hi && !bisect;
            double guess = newton_ok ? newton : ((bisect || !isfinite(falsi)) ? mid : falsi);
            tau = clip(guess, lo + 0.5 * tol, hi - 0.5 * tol);
        } else if (st == PROBE) {
            tau = tau_probe;
        } else {
            tau = 0.0;
        }
        double y_try[6], f_try[6], comp1[3], dcomp1[3];
        rk4(p, ln.y, tau, k1, ln.u_hold, ln.mode, y_try);
        rhs(p, y_try, ln.u_hold, ln.mode, f_try);
        components(p, y_try, ln.mode, ln.started, ln.xi_hold, ln.L, f_try, comp1, dcomp1);
        double c0 = event_value(comp0);
        double c_try = event_value(comp1);
        double d_try = event_rate(comp1, dcomp1);
        int hit = c_try >= 0.0;
        int in_step = st == STEP, in_refine = st == REFINE, in_probe = st == PROBE;
        int in_restart = st == RESTART;
        int suspect = 0;
        double theta = 0.5;
        /* only a STEP reads the probe test, and not where the step is surely quiet */
        if (p->interpolant_check != 0.0 && in_step && !hit
            && !surely_quiet(comp0, dcomp0, comp1, dcomp1, tau))
            suspect = hermite_suspect(comp0, dcomp0, comp1, dcomp1, tau, &theta);

        /* the REFINE bracket (also started by a STEP or PROBE that hits) */
        int start_refine = (in_step || in_probe) && hit;
        int take_hi = start_refine || (in_refine && hit);
        int take_lo = in_refine && !hit;
        double new_lo = start_refine ? 0.0 : (take_lo ? tau : lo);
        double new_hi = take_hi ? tau : hi;
        double new_c_lo = start_refine ? c0
                          : (take_lo ? c_try : ((in_refine && side == -1) ? 0.5 * c_lo : c_lo));
        double new_c_hi = take_hi ? c_try : ((in_refine && side == 1) ? 0.5 * c_hi : c_hi);
        int new_side = start_refine ? 0 : (in_refine ? (hit ? -1 : 1) : side);
        if (take_hi)
            for (int i = 0; i < 6; i++) y_hi[i] = y_try[i];
        double width = new_hi - new_lo;
        int halved = start_refine || (width <= 0.5 * width_ref);
        width_ref = halved ? width : width_ref;
        stall = halved ? 0 : stall + 1;
        int converged = (start_refine || in_refine) && (new_hi - new_lo <= tol);
        /* the plain step-end loop: a hit is an event at the step's end, not located */
        if (p->step_end_only != 0.0 && start_refine) converged = 1;
        lo = new_lo, hi = new_hi, c_lo = new_c_lo, c_hi = new_c_hi, side = new_side;

        int probe_now = in_step && !hit && suspect;
        int step_plain = in_step && !hit && !suspect;
        int accept_plain = step_plain || (in_probe && !hit);

        if (in_step && hit) {
            tau_last = hermite_root(comp0, dcomp0, comp1, dcomp1, tau) * tau;
            c_last = 0.0;
            d_last = 1.0;
        } else {
            tau_last = tau;
            c_last = c_try;
            d_last = d_try;
        }
        if (probe_now) {
            for (int i = 0; i < 6; i++) y_full[i] = y_try[i];
            tau_full = tau;
            tau_probe = theta * tau;
            n_probes += 1;
        }
        n_iter += 1;

        if (converged) {
            double t_new = ln.t + hi;
            record_entry(p, &ln, ln.t, norm_xt_of_y(ln.y), t_new, norm_xt_of_y(y_hi));
            land(p, &ln, t_new, y_hi, 1);
        } else if (accept_plain) {
            const double *y_plain = in_probe ? y_full : y_try;
            double t_new = ln.t + (in_probe ? tau_full : tau);
            record_entry(p, &ln, ln.t, norm_xt_of_y(ln.y), t_new, norm_xt_of_y(y_plain));
            ln.t = t_new;
            for (int i = 0; i < 6; i++) ln.y[i] = y_plain[i];
        }
        if (step_plain || in_restart) {
            for (int i = 0; i < 6; i++) k1[i] = f_try[i];
            for (int j = 0; j < 3; j++) comp0[j] = comp1[j], dcomp0[j] = dcomp1[j];
            /* the decrease on [t_i, t_{i+1}) at each new point, with the control from it on */
            if (ln.started && comp1[1] >= 0.0) {
                double margin = decrease(p, y_try, f_try);
                if (margin > ln.decrease_max) ln.decrease_max = margin, ln.t_decrease_max = ln.t;
            }
        }
        int next = (step_plain || in_restart) ? STEP
                   : ((accept_plain || converged) ? RESTART
                      : ((start_refine || in_refine) ? REFINE : (probe_now ? PROBE : st)));
        double yn = 0.0;
        for (int i = 0; i < 6; i++) yn = yn + ln.y[i] * ln.y[i];
        yn = sqrt(yn);
        diverged = diverged || !isfinite(yn) || yn > p->divergence_bound;
        ln.status = (ln.t >= horizon || diverged || ln.overflow) ? DONE : next;
    }
    *n_events = ln.n_events;
    *t_end = ln.t;
    *flags = (ln.overflow ? FLAG_OVERFLOW : 0) | (diverged ? FLAG_DIVERGED : 0)
             | (ln.status != DONE ? FLAG_TRUNCATED : 0);
    *n_iter_out = n_iter;
    *n_probes_out = n_probes;
    stats[ST_T_ENTRY] = ln.t_entry;
    stats[ST_T_ENTRY_R1] = ln.t_entry_r1;
    stats[ST_EVENTS_BEFORE_ENTRY] = ln.entered ? ln.events_before_entry : ln.n_events;
    stats[ST_DECREASE_MAX] = ln.decrease_max;
    stats[ST_T_DECREASE_MAX] = ln.t_decrease_max;
}

/* The batch: y0s (batch x 6), modes (batch), event_times (batch x max_events, or NULL),
 * stats (batch x N_STATS). */
int et_rollout(const double *params, long batch, const double *y0s, const double *modes,
               double *event_times, int *n_events, double *t_end, int *flags, long *n_iter,
               long *n_probes, double *stats, int threads) {
    const Params *p = (const Params *)params;
    long max_events = (long)p->max_events;
#ifdef _OPENMP
    if (threads > 0) omp_set_num_threads(threads);
#endif
#pragma omp parallel for schedule(dynamic, 16)
    for (long b = 0; b < batch; b++) {
        run_lane(p, y0s + 6 * b, modes[b], event_times ? event_times + max_events * b : NULL,
                 n_events + b, t_end + b, flags + b, n_iter + b, n_probes + b,
                 stats + N_STATS * b);
    }
    return 0;
}
