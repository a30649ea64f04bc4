/* Algorithm 1 in C: the Python controller's iteration (impc_framework/control), one call per
 * time step. Each function names the Python it mirrors; the tests compare them QP by QP.
 *
 * QP data: CVXPY's affine map theta -> (A.x, q, l, u) of Eq. (16), exported as a constant
 * sparse matrix (cftoc/parametric.py), fed with the linearization at the iterate
 * (CFTOC.set_parameters). QP solve: DAQP on the condensed QP with the omega slacks as soft
 * rows (impc_solvers/daqp_.py), its answer checked against the original rows
 * (solvers/checks.py). Scheme: TrustRegion with its Merit, or FullStep
 * (control/iteration.py); the step around it (control/controller.py).
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "daqp/api.h"
#include "daqp/daqp.h"
#include "daqp/utils.h"
#include "impc.h"
#include "impc_def.h"
#ifdef IMPC_WITH_PIQP
#include "impc_piqp.h"
#endif

#define RESIDUAL_FACTOR 10.0   /* solvers/checks.py */
#define INACCURATE_FACTOR 1e3
#define VERDICT_MARGIN 10.0    /* control/iteration.py */
#define MIN_RADIUS 1e-9
#define PRED_TOL 1e-12
#define HARD_RHO 1e-12         /* impc_solvers/daqp_.py */
#define RAW_SIZE 320
#define MESSAGE_SIZE 480

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static double dmax(double a, double b) { return a > b ? a : b; }
static double dmin(double a, double b) { return a < b ? a : b; }

/* ------------------------------------------------------------------ workspace */

typedef struct {
    const impc_qp_def *d;
    double *theta, *mapped, *q_buf, *u_full;
    double *Ax, *q, *l, *u;       /* views of the current data */
    double *z, *Az, *viol;
    /* condensing */
    double *S;                    /* (n_x, n_v + 1): [S | x_hat] */
    double *H, *f, *C, *offset, *bu, *bl, *lam, *v;
    int *sense;
    int *W, *inW, nW;             /* DAQP's rows: positions in the kept rows, and back */
    int *row_state, *bound_state; /* ACTIVE | LOWER of the last solution */
    double *kappa, *omega_ref, *scale;
    int *hard;
    DAQPProblem prob;
    DAQPWorkspace work;
    DAQPSettings settings;
    int set_up, ready;
#ifdef IMPC_WITH_PIQP
    /* PIQP's copy of the rows: values gathered from A.x, l, u at every QP */
    double *Ae_x, *G_x, *b, *h_l, *h_u, *x_l, *x_u;
    piqp_csc P_csc, Ae_csc, G_csc;
    piqp_settings piqp_settings;
    piqp_workspace *piqp;
#endif
} qp_ws;

typedef struct {
    int status;                   /* IMPC_QP_* */
    double model_value, residual;
    double elastic_max;
    int iterations;
    double times[IMPC_T_COLS];
} qp_outcome;

struct impc_workspace {
    const impc_model *m;
    int record;
    const double **arg;
    double **res;
    int *iw;
    double *w;
    /* the step's world */
    double t, *times, *p, *z_ref, *bar_p;
    int have_prev;
    double *U_prev;
    qp_ws qp[2];
    /* the iteration */
    double *Xbar, *Ubar, *Xqp, *Uqp, *omega_qp, *Xtrial, *Utrial, *Xalpha, *Ualpha;
    double *lower, *upper, *lo_box, *hi_box, *omega;
    /* the merit */
    double *mz, *md, *mWd, *psi, *mrows;
    /* results */
    double *u_out, *X_out, *U_out, *omega_out, *rows, *errors, *iterates;
    int *qp_iterations;
    int n_qp, n_errors, n_iterates, status;
    double projection, time_s;
    char raw[RAW_SIZE], message[MESSAGE_SIZE];
};

static void *alloc(size_t count, size_t size, int *failed) {
    void *ptr = calloc(count > 0 ? count : 1, size);
    if (ptr == NULL) *failed = 1;
    return ptr;
}

static int qp_alloc(qp_ws *s, const impc_qp_def *d, const impc_model *m) {
    int failed = 0;
    const impc_condensed *c = &d->daqp;
    int nv = c->n_v, nr = c->n_rows, nx = c->n_x;
    s->d = d;
    s->theta = alloc(d->theta_size, sizeof(double), &failed);
    s->mapped = alloc(d->map_rows, sizeof(double), &failed);
    s->q_buf = alloc(d->n_var, sizeof(double), &failed);
    s->u_full = alloc(d->n_con, sizeof(double), &failed);
    s->z = alloc(d->n_var, sizeof(double), &failed);
    s->Az = alloc(d->n_con, sizeof(double), &failed);
    s->viol = alloc(d->n_con, sizeof(double), &failed);
    s->S = alloc((size_t)nx * (nv + 1), sizeof(double), &failed);
    s->H = alloc((size_t)nv * nv, sizeof(double), &failed);
    s->f = alloc(nv, sizeof(double), &failed);
    s->C = alloc((size_t)nr * nv, sizeof(double), &failed);
    s->offset = alloc(nr, sizeof(double), &failed);
    s->bu = alloc(nv + nr, sizeof(double), &failed);
    s->bl = alloc(nv + nr, sizeof(double), &failed);
    s->lam = alloc(nv + nr, sizeof(double), &failed);
    s->v = alloc(nv, sizeof(double), &failed);
    s->sense = alloc(nv + nr, sizeof(int), &failed);
    s->W = alloc(nr, sizeof(int), &failed);
    s->inW = alloc(nr, sizeof(int), &failed);
    s->row_state = alloc(nr, sizeof(int), &failed);
    s->bound_state = alloc(nv, sizeof(int), &failed);
    s->kappa = alloc(c->n_soft, sizeof(double), &failed);
    s->omega_ref = alloc(c->n_soft, sizeof(double), &failed);
    s->scale = alloc(c->n_soft, sizeof(double), &failed);
    s->hard = alloc(c->n_soft, sizeof(int), &failed);
#ifdef IMPC_WITH_PIQP
    if (d->backend == IMPC_PIQP) {
        const impc_split *sp = &d->split;
        s->Ae_x = alloc(sp->Ae_p[d->n_var], sizeof(double), &failed);
        s->G_x = alloc(sp->G_p[d->n_var], sizeof(double), &failed);
        s->b = alloc(sp->n_eq, sizeof(double), &failed);
        s->h_l = alloc(sp->n_ineq, sizeof(double), &failed);
        s->h_u = alloc(sp->n_ineq, sizeof(double), &failed);
        s->x_l = alloc(d->n_var, sizeof(double), &failed);
        s->x_u = alloc(d->n_var, sizeof(double), &failed);
        piqp_csc P = {d->n_var, d->n_var, d->P_p[d->n_var], (int *)d->P_p, (int *)d->P_i, (double *)d->P_x};
        piqp_csc A = {sp->n_eq, d->n_var, sp->Ae_p[d->n_var], (int *)sp->Ae_p, (int *)sp->Ae_i, s->Ae_x};
        piqp_csc G = {sp->n_ineq, d->n_var, sp->G_p[d->n_var], (int *)sp->G_p, (int *)sp->G_i, s->G_x};
        s->P_csc = P;
        s->Ae_csc = A;
        s->G_csc = G;
        piqp_set_default_settings_sparse(&s->piqp_settings);
        s->piqp_settings.eps_abs = s->piqp_settings.eps_rel = m->tolerance;
        s->piqp_settings.eps_duality_gap_abs = s->piqp_settings.eps_duality_gap_rel = m->tolerance;
        s->piqp_settings.max_iter = m->iter_limit;
        s->piqp_settings.preconditioner_reuse_on_update = 1;
        s->piqp = NULL;
    }
#endif
    if (failed) return -1;
    memcpy(s->theta, d->theta0, sizeof(double) * d->theta_size);
    for (int i = 0; i < d->n_con; i++) s->u_full[i] = INFINITY;
    s->Ax = s->mapped;
    if (d->q_varies) {
        s->q = s->mapped + d->nnz_A;
    } else {
        memcpy(s->q_buf, d->q_fixed, sizeof(double) * d->n_var);
        s->q = s->q_buf;
    }
    s->l = s->mapped + d->nnz_A + (d->q_varies ? d->n_var : 0);
    s->u = s->u_full;
    /* DAQP set up once, here, on a well-posed stand-in (identity H, no bounds), with every
     * soft row marked soft so that its workspace has room for all of them: every QP then
     * updates its data in place, and a step allocates nothing. */
    for (int i = 0; i < nv; i++) s->H[i * nv + i] = 1.0;
    for (int i = 0; i < nv + nr; i++) {
        s->bu[i] = INFINITY;
        s->bl[i] = -INFINITY;
        s->sense[i] = 0;
    }
    for (int k = 0; k < c->n_soft; k++) s->sense[nv + k] = SOFT; /* soft rows come first */
    s->prob.n = nv;
    s->prob.m = nv + nr;
    s->prob.ms = nv;
    s->prob.H = s->H;
    s->prob.f = s->f;
    s->prob.A = s->C;
    s->prob.bupper = s->bu;
    s->prob.blower = s->bl;
    s->prob.sense = s->sense;
    daqp_default_settings(&s->settings);
    s->settings.primal_tol = m->tolerance;
    s->settings.iter_limit = m->iter_limit;
    s->settings.rho_soft = 1.0; /* each soft row is scaled to its own weight */
    s->settings.eps_prox = c->eps_prox;
    if (c->eps_prox > 0 && m->tolerance < s->settings.eta_prox) s->settings.eta_prox = m->tolerance;
    memset(&s->work, 0, sizeof s->work);
    s->work.settings = &s->settings;
    if (d->backend == IMPC_DAQP && nv > 0 && setup_daqp(&s->prob, &s->work, NULL) < 0) return -1;
    s->set_up = d->backend == IMPC_DAQP && nv > 0;
    s->ready = 0;
    return 0;
}

static void qp_free(qp_ws *s) {
    if (s->set_up) {
        s->work.settings = NULL; /* ours, not DAQP's */
        free_daqp_workspace(&s->work);
        free_daqp_ldp(&s->work);
    }
#ifdef IMPC_WITH_PIQP
    if (s->d->backend == IMPC_PIQP) {
        if (s->piqp != NULL) piqp_cleanup(s->piqp);
        void *own[] = {s->Ae_x, s->G_x, s->b, s->h_l, s->h_u, s->x_l, s->x_u};
        for (size_t i = 0; i < sizeof own / sizeof own[0]; i++) free(own[i]);
    }
#endif
    void *blocks[] = {s->theta, s->mapped, s->q_buf, s->u_full, s->z, s->Az, s->viol, s->S,
                      s->H, s->f, s->C, s->offset, s->bu, s->bl, s->lam, s->v, s->sense,
                      s->W, s->inW, s->row_state, s->bound_state, s->kappa, s->omega_ref,
                      s->scale, s->hard};
    for (size_t i = 0; i < sizeof blocks / sizeof blocks[0]; i++) free(blocks[i]);
}

impc_sizes impc_problem_sizes(void) {
    const impc_model *m = &IMPC_MODEL;
    impc_sizes s = {m->n, m->q, m->N, m->n_barriers, m->mcbf, m->n_p, m->max_iterations, m->dt};
    return s;
}

impc_workspace *impc_init(int record_iterates) {
    const impc_model *m = &IMPC_MODEL;
    impc_workspace *ws = calloc(1, sizeof *ws);
    if (ws == NULL) return NULL;
    int failed = 0, N = m->N, n = m->n, q = m->q;
    ws->m = m;
    ws->record = record_iterates;
    ws->arg = alloc(m->sz_arg, sizeof(double *), &failed);
    ws->res = alloc(m->sz_res, sizeof(double *), &failed);
    ws->iw = alloc(m->sz_iw, sizeof(int), &failed);
    ws->w = alloc(m->sz_w, sizeof(double), &failed);
    ws->times = alloc(N + 1, sizeof(double), &failed);
    ws->p = alloc(m->n_p, sizeof(double), &failed);
    ws->z_ref = alloc(m->z_size, sizeof(double), &failed);
    ws->U_prev = alloc((size_t)N * q, sizeof(double), &failed);
    double **arrays[] = {&ws->Xbar, &ws->Xqp, &ws->Xtrial, &ws->Xalpha, &ws->X_out};
    for (size_t i = 0; i < sizeof arrays / sizeof arrays[0]; i++)
        *arrays[i] = alloc((size_t)(N + 1) * n, sizeof(double), &failed);
    double **inputs[] = {&ws->Ubar, &ws->Uqp, &ws->Utrial, &ws->Ualpha, &ws->lower,
                         &ws->upper, &ws->lo_box, &ws->hi_box, &ws->U_out};
    for (size_t i = 0; i < sizeof inputs / sizeof inputs[0]; i++)
        *inputs[i] = alloc((size_t)N * q, sizeof(double), &failed);
    size_t n_omega = (size_t)m->n_barriers * m->mcbf * N;
    ws->omega = alloc(n_omega, sizeof(double), &failed);
    ws->omega_qp = alloc(n_omega, sizeof(double), &failed);
    ws->omega_out = alloc(n_omega, sizeof(double), &failed);
    ws->mz = alloc(m->z_size, sizeof(double), &failed);
    ws->md = alloc(m->z_size, sizeof(double), &failed);
    ws->mWd = alloc(m->z_size, sizeof(double), &failed);
    ws->psi = alloc(N + 1, sizeof(double), &failed);
    ws->mrows = alloc(m->merit_rows, sizeof(double), &failed);
    ws->u_out = alloc(q, sizeof(double), &failed);
    ws->rows = alloc((size_t)m->max_iterations * IMPC_T_COLS, sizeof(double), &failed);
    ws->errors = alloc(m->max_iterations, sizeof(double), &failed);
    ws->qp_iterations = alloc(m->max_iterations, sizeof(int), &failed);
    if (record_iterates)
        ws->iterates = alloc((size_t)m->max_iterations * (N + 1) * n, sizeof(double), &failed);
    int own = 0;
    for (int b = 0; b < m->n_barriers; b++) own += m->bar_own_world[b] ? 0 : 1;
    ws->bar_p = NULL;
    for (int k = 0; k < N; k++)
        for (int i = 0; i < q; i++) {
            ws->lo_box[k * q + i] = m->u_lower[i];
            ws->hi_box[k * q + i] = m->u_upper[i];
        }
    if (failed || qp_alloc(&ws->qp[0], m->hard, m) < 0 ||
        (m->has_elastic && qp_alloc(&ws->qp[1], m->elastic, m) < 0)) {
        impc_free(ws);
        return NULL;
    }
    (void)own;
    impc_reset(ws);
    return ws;
}

void impc_free(impc_workspace *ws) {
    if (ws == NULL) return;
    qp_free(&ws->qp[0]);
    if (ws->m->has_elastic) qp_free(&ws->qp[1]);
    void *blocks[] = {ws->arg, ws->res, ws->iw, ws->w, ws->times, ws->p, ws->z_ref,
                      ws->U_prev, ws->Xbar, ws->Xqp, ws->Xtrial, ws->Xalpha, ws->X_out,
                      ws->Ubar, ws->Uqp, ws->Utrial, ws->Ualpha, ws->lower, ws->upper,
                      ws->lo_box, ws->hi_box, ws->U_out, ws->omega, ws->omega_qp,
                      ws->omega_out, ws->mz, ws->md, ws->mWd, ws->psi, ws->mrows, ws->u_out,
                      ws->rows, ws->errors, ws->qp_iterations, ws->iterates};
    for (size_t i = 0; i < sizeof blocks / sizeof blocks[0]; i++) free(blocks[i]);
    free(ws);
}

void impc_reset(impc_workspace *ws) {
    ws->have_prev = 0;
    ws->qp[0].ready = 0;
    ws->qp[1].ready = 0;
}

/* ------------------------------------------------------------------ generated functions */

static void call(impc_workspace *ws, impc_casadi_fn fn, const double *const *in, int n_in,
                 double *const *out, int n_out) {
    for (int i = 0; i < n_in; i++) ws->arg[i] = in[i];
    for (int i = 0; i < n_out; i++) ws->res[i] = out[i];
    fn(ws->arg, ws->res, ws->iw, ws->w, 0);
}

void impc_plant(impc_workspace *ws, const double *x, const double *u, double *x_next) {
    const double *in[2] = {x, u};
    double *out[1] = {x_next};
    call(ws, ws->m->f, in, 2, out, 1);
}

/* The parameters a barrier's functions see: the model's, or its own world's defaults. */
static const double *barrier_parameters(const impc_workspace *ws, int b) {
    const impc_model *m = ws->m;
    return m->bar_own_world[b] ? ws->p : m->bar_defaults + m->bar_defaults_start[b];
}

static void rollout(impc_workspace *ws, const double *x0, const double *U, double *X) {
    const impc_model *m = ws->m;
    memcpy(X, x0, sizeof(double) * m->n);
    for (int k = 0; k < m->N; k++)
        impc_plant(ws, X + (size_t)k * m->n, U + (size_t)k * m->q, X + (size_t)(k + 1) * m->n);
}

/* CFTOC.set_time: the times of the prediction steps and, with a moving reference, the
 * references of every step (into theta's zr and the merit's z_r). */
static void set_time(impc_workspace *ws, double t, const double *p) {
    const impc_model *m = ws->m;
    int N = m->N, n = m->n, q = m->q;
    ws->t = t;
    for (int k = 0; k <= N; k++) ws->times[k] = t + m->dt * k;
    if (p != NULL)
        memcpy(ws->p, p, sizeof(double) * m->n_p);
    else
        memcpy(ws->p, m->p_defaults, sizeof(double) * m->n_p);
    memcpy(ws->z_ref, m->z_ref, sizeof(double) * m->z_size);
    if (!m->reference_varies) return;
    double input_ref[64];
    for (int k = 0; k <= N; k++) {
        const double *in[2] = {&ws->times[k], ws->p};
        double *out[2] = {ws->z_ref + (size_t)k * n, input_ref};
        call(ws, m->reference, in, 2, out, 2);
        if (k < N) memcpy(ws->z_ref + m->n_state_vars + (size_t)k * q, input_ref, sizeof(double) * q);
    }
    for (int e = 0; e < 2; e++) {
        if (e == 1 && !m->has_elastic) break;
        qp_ws *s = &ws->qp[e];
        if (s->d->off_zr >= 0)
            memcpy(s->theta + s->d->off_zr, ws->z_ref,
                   sizeof(double) * (m->n_state_vars + m->n_input_vars));
    }
}

/* ------------------------------------------------------------------ QP data */

/* CFTOC.set_parameters and set_input_bounds into theta, then ParametricQP's map. */
static void qp_data(impc_workspace *ws, qp_ws *s, const double *x0, const double *Xbar,
                    const double *Ubar, const double *lower, const double *upper) {
    const impc_model *m = ws->m;
    const impc_qp_def *d = s->d;
    int N = m->N, n = m->n, q = m->q;
    double *theta = s->theta;
    for (int k = 0; k < N; k++) {
        const double *in[3] = {Xbar + (size_t)k * n, Ubar + (size_t)k * q, Xbar + (size_t)(k + 1) * n};
        double *out[3] = {theta + d->off_a + (size_t)k * m->nnz_a,
                          theta + d->off_b + (size_t)k * m->nnz_b,
                          theta + d->off_r + (size_t)k * n};
        call(ws, m->stage, in, 3, out, 3);
    }
    memcpy(theta + d->off_x0, x0, sizeof(double) * n);
    for (int b = 0; b < m->n_barriers; b++) {
        int L = m->bar_L[b];
        const int *index = m->bar_index + m->bar_index_start[b];
        double *G = theta + d->off_G[b], *e = theta + d->off_e[b];
        const double *pb = barrier_parameters(ws, b);
        for (int k = 0; k <= N; k++) {
            const double *in[3] = {Xbar + (size_t)k * n, &ws->times[k], pb};
            double *out[2] = {G + (size_t)k * L, e + k};
            call(ws, m->plane[b], in, 3, out, 2);
        }
        double h0 = e[0];
        for (int j = 0; j < L; j++) h0 += G[j] * x0[index[j]];
        theta[d->off_h0[b]] = h0;
    }
    const double *bounds[2] = {lower, upper};
    const int *masks[2] = {d->ulo_mask, d->uhi_mask};
    int offsets[2] = {d->off_ulo, d->off_uhi};
    for (int side = 0; side < 2; side++) {
        if (offsets[side] < 0) continue;
        double *view = theta + offsets[side];
        int at = 0;
        for (int k = 0; k < N; k++)
            for (int i = 0; i < q; i++)
                if (masks[side][i]) view[at++] = bounds[side][k * q + i];
    }
    for (int r = 0; r < d->map_rows; r++) {
        double acc = 0.0;
        for (int jj = d->M_p[r]; jj < d->M_p[r + 1]; jj++) acc += d->M_x[jj] * theta[d->M_j[jj]];
        s->mapped[r] = acc;
    }
    int eq_u = d->nnz_A + (d->q_varies ? d->n_var : 0) + d->n_con;
    memcpy(s->u_full, s->mapped + eq_u, sizeof(double) * d->n_eq);
}

/* CheckedSolver's scan: the first non-finite entry, as its message, or 0. */
static int nonfinite(char *raw, const char *name, const double *values, int size, double allowed) {
    int bad = 0, first = -1;
    for (int i = 0; i < size; i++)
        if (!isfinite(values[i]) && values[i] != allowed) {
            if (first < 0) first = i;
            bad++;
        }
    if (!bad) return 0;
    snprintf(raw, RAW_SIZE,
             "non-finite QP data: %d entries of %s, first %s[%d] = %g; not passed to daqp", bad,
             name, name, first, values[first]);
    return 1;
}

/* ------------------------------------------------------------------ DAQP on the condensed QP */

/* _DAQPSolver._condense, the part every row shares: [S | x_hat], H, f and the bounds of v.
 * Returns 0, or -1 when the data break the structure (raw says how). */
static int condense(qp_ws *s, char *raw) {
    const impc_condensed *c = &s->d->daqp;
    const double *Ax = s->Ax, *q = s->q, *l = s->l, *u = s->u;
    int nx = c->n_x, nv = c->n_v, w = nv + 1;
    double *S = s->S, *H = s->H, *f = s->f;
    /* [S | x_hat] = E_x^-1 [-E_v | l_eq] by forward substitution: E_x is unit lower-triangular */
    memset(S, 0, sizeof(double) * (size_t)nx * w);
    for (int k = 0; k < c->n_Ev; k++) S[(size_t)c->Ev_row[k] * w + c->Ev_col[k]] = -Ax[c->Ev_a[k]];
    for (int i = 0; i < nx; i++) {
        double *Si = S + (size_t)i * w;
        Si[nv] = l[i];
        for (int jj = c->E_p[i]; jj < c->E_p[i + 1]; jj++) {
            int j = c->E_j[jj];
            double e = Ax[c->E_a[jj]];
            const double *Sj = S + (size_t)j * w;
            int last = c->S_last[j];
            for (int a = 0; a < last; a++) Si[a] -= e * Sj[a];
            Si[nv] -= e * Sj[nv];
        }
    }
    /* H = S' P_xx S + P_vv, f = S' (P_xx x_hat + q_x) + q_v (+ the cross terms) */
    memcpy(H, c->P_vv, sizeof(double) * (size_t)nv * nv);
    for (int a = 0; a < nv; a++) f[a] = q[c->v[a]];
    if (c->P_xx_diagonal) {
        for (int i = 0; i < nx; i++) {
            const double *Si = S + (size_t)i * w;
            int last = c->S_last[i];
            double d = c->p_xx[i], g = d * Si[nv] + q[i];
            for (int a = 0; a < last; a++) {
                double da = d * Si[a];
                double *Ha = H + (size_t)a * nv;
                for (int b = 0; b <= a; b++) Ha[b] += da * Si[b];
                f[a] += Si[a] * g;
            }
        }
    } else {
        for (int i = 0; i < nx; i++) {
            const double *Si = S + (size_t)i * w;
            double g = q[i];
            for (int jj = c->Pxx_p[i]; jj < c->Pxx_p[i + 1]; jj++)
                g += c->Pxx_x[jj] * S[(size_t)c->Pxx_i[jj] * w + nv];
            for (int a = 0; a < c->S_last[i]; a++) f[a] += Si[a] * g;
            for (int jj = c->Pxx_p[i]; jj < c->Pxx_p[i + 1]; jj++) {
                int r = c->Pxx_i[jj];
                const double *Sr = S + (size_t)r * w;
                double val = c->Pxx_x[jj];
                for (int a = 0; a < c->S_last[i]; a++) {
                    double *Ha = H + (size_t)a * nv;
                    double da = val * Si[a];
                    int stop = a + 1 < c->S_last[r] ? a + 1 : c->S_last[r];
                    for (int b = 0; b < stop; b++) Ha[b] += da * Sr[b];
                }
            }
        }
    }
    for (int a = 0; a < nv; a++)
        for (int b = 0; b < a; b++) H[(size_t)b * nv + a] = H[(size_t)a * nv + b];
    for (int b = 0; b < nv; b++)
        for (int jj = c->Pxv_p[b]; jj < c->Pxv_p[b + 1]; jj++) {
            int i = c->Pxv_i[jj];
            double val = c->Pxv_x[jj];
            const double *Si = S + (size_t)i * w;
            for (int a = 0; a < nv; a++) {
                H[(size_t)a * nv + b] += Si[a] * val;
                H[(size_t)b * nv + a] += Si[a] * val;
            }
            f[b] += val * Si[nv];
        }
    /* BoundRows.update: single-entry rows as the kept variables' bounds */
    for (int a = 0; a < nv; a++) {
        s->bl[a] = -INFINITY;
        s->bu[a] = INFINITY;
    }
    for (int g = 0; g < c->n_bound_vars; g++) {
        int stop = g + 1 < c->n_bound_vars ? c->bound_start[g + 1] : c->n_bound;
        double lo = -INFINITY, hi = INFINITY;
        for (int k = c->bound_start[g]; k < stop; k++) {
            double a = Ax[c->bound_entry[k]];
            if (a == 0.0) {
                snprintf(raw, RAW_SIZE,
                         "bounds: the only coefficient of row %d became 0; set the solver up again",
                         c->bound_row[k]);
                return -1;
            }
            double rl = l[c->bound_row[k]], ru = u[c->bound_row[k]];
            lo = dmax(lo, (a < 0 ? ru : rl) / a);
            hi = dmin(hi, (a < 0 ? rl : ru) / a);
        }
        s->bl[c->bound_var[g]] = lo;
        s->bu[c->bound_var[g]] = hi;
    }
    return 0;
}

/* Row r of the kept rows into position j of DAQP's rows: C v = C_v v + I_x S v against bounds
 * shifted by I_x x_hat; a soft slack's row (the first n_soft positions) shifted by kappa
 * omega_r and scaled to its weight p / kappa^2 (_soften; DAQP 0.5's soft rows share one
 * weight), hard when rho = kappa^2 / p is tiny. */
static void build_row(qp_ws *s, int j) {
    const impc_condensed *c = &s->d->daqp;
    const double *Ax = s->Ax;
    int nv = c->n_v, w = nv + 1, r = s->W[j];
    double *Cr = s->C + (size_t)j * nv, off = 0.0;
    memset(Cr, 0, sizeof(double) * nv);
    for (int jj = c->Cv_p[r]; jj < c->Cv_p[r + 1]; jj++) Cr[c->Cv_j[jj]] = Ax[c->Cv_a[jj]];
    for (int jj = c->Ix_p[r]; jj < c->Ix_p[r + 1]; jj++) {
        int i = c->Ix_j[jj];
        double a = Ax[c->Ix_a[jj]];
        const double *Si = s->S + (size_t)i * w;
        for (int b = 0; b < c->S_last[i]; b++) Cr[b] += a * Si[b];
        off += a * Si[nv];
    }
    s->offset[j] = off;
    int at = nv + j;
    s->bu[at] = s->u[c->rows[r]] - off;
    s->bl[at] = s->l[c->rows[r]] - off;
    s->sense[at] = s->row_state[r];
    if (j >= c->n_soft) return;
    int k = j;
    double kappa = Ax[c->soft_a[k]], p = c->soft_p[k];
    double omega_ref = -s->q[c->soft_col[k]] / p, rho = kappa * kappa / p;
    s->kappa[k] = kappa;
    s->omega_ref[k] = omega_ref;
    s->bu[at] -= kappa * omega_ref;
    s->bl[at] -= kappa * omega_ref;
    s->hard[k] = rho < HARD_RHO;
    s->scale[k] = s->hard[k] ? 1.0 : 1.0 / sqrt(rho);
    if (s->hard[k]) return;
    s->sense[at] |= SOFT;
    double sc = s->scale[k];
    for (int b = 0; b < nv; b++) Cr[b] *= sc;
    s->bu[at] *= sc;
    s->bl[at] *= sc;
}

/* The rows DAQP is given: every soft row, then the rows active in the last solution. The
 * rest are only checked (screened) after each solve, and added where violated: DAQP's work
 * is proportional to its rows, most of which (the state box) are never active. */
static void screen_rows(qp_ws *s) {
    const impc_condensed *c = &s->d->daqp;
    for (int r = 0; r < c->n_rows; r++) s->inW[r] = -1;
    s->nW = 0;
    for (int k = 0; k < c->n_soft; k++) {
        s->inW[c->soft_row[k]] = s->nW;
        s->W[s->nW++] = c->soft_row[k];
    }
    for (int r = 0; r < c->n_rows; r++)
        if (s->inW[r] < 0 && (s->row_state[r] & ACTIVE)) {
            s->inW[r] = s->nW;
            s->W[s->nW++] = r;
        }
}

/* Whether DAQP's v misses a hard row or a bound by more than ten times the tier. */
static int violates(const qp_ws *s, double tolerance) {
    const impc_condensed *c = &s->d->daqp;
    int nv = c->n_v;
    double tol = 10.0 * tolerance;
    const double *v = s->v;
    for (int a = 0; a < nv; a++)
        if (v[a] < s->bl[a] - tol || v[a] > s->bu[a] + tol || isnan(v[a])) return 1;
    for (int j = 0; j < s->nW; j++) {
        if (s->sense[nv + j] & SOFT) continue;
        double t = 0.0;
        const double *Cr = s->C + (size_t)j * nv;
        for (int b = 0; b < nv; b++) t += Cr[b] * v[b];
        if (t < s->bl[nv + j] - tol || t > s->bu[nv + j] + tol || isnan(t)) return 1;
    }
    return 0;
}

/* A cold start: every constraint leaves the working set (a new DAQP model's state). */
static void daqp_cold(qp_ws *s) {
    const impc_condensed *c = &s->d->daqp;
    for (int a = 0; a < c->n_v; a++) s->bound_state[a] = 0;
    for (int r = 0; r < c->n_rows; r++) s->row_state[r] = 0;
}

/* DAQP's problem is the bounds and the first nW rows; its working set is rebuilt from the
 * sense flags (the active constraints of the last solve, or none). */
static int daqp_load(qp_ws *s, int mask) {
    const impc_condensed *c = &s->d->daqp;
    int nv = c->n_v, m = nv + s->nW;
    DAQPWorkspace *work = &s->work;
    for (int a = 0; a < nv; a++) s->sense[a] = s->bound_state[a];
    s->prob.m = m;
    work->m = m;
    int flag = update_ldp(mask | UPDATE_sense, work);
    if (flag < 0) return flag;
    if (activate_constraints(work) < 0) {
        /* the last working set is singular for the new data: start cold */
        for (int i = 0; i < m; i++) s->sense[i] &= SOFT;
        flag = update_ldp(UPDATE_sense | UPDATE_d, work);
        if (flag < 0) return flag;
        reset_daqp_workspace(work);
    }
    return 1;
}

/* The active flags of DAQP's solution, kept for the next QP's start. */
static void save_state(qp_ws *s) {
    const impc_condensed *c = &s->d->daqp;
    int nv = c->n_v;
    const int *sense = s->work.sense;
    for (int a = 0; a < nv; a++)
        s->bound_state[a] = (sense[a] & IMMUTABLE) ? 0 : sense[a] & (ACTIVE | LOWER);
    for (int r = 0; r < c->n_rows; r++) s->row_state[r] = 0;
    for (int j = 0; j < s->nW; j++) {
        int flags = sense[nv + j];
        s->row_state[s->W[j]] = (flags & IMMUTABLE) ? 0 : flags & (ACTIVE | LOWER);
    }
}

static const char *solver_name(const impc_qp_def *d) {
    return d->backend == IMPC_PIQP ? "piqp" : "daqp";
}

static int qp_status(int flag) {
    switch (flag) {
    case EXIT_OPTIMAL:
    case EXIT_SOFT_OPTIMAL: return IMPC_QP_SOLVED;
    case EXIT_INFEASIBLE: return IMPC_QP_INFEASIBLE;
    case EXIT_UNBOUNDED: return IMPC_QP_DUAL_INFEASIBLE;
    case EXIT_ITERLIMIT: return IMPC_QP_MAX_ITERATIONS;
    default: return IMPC_QP_SOLVER_ERROR;
    }
}

/* _DAQPSolver._full: z from v, each soft row's omega met exactly from its row. */
static void recover(qp_ws *s) {
    const impc_condensed *c = &s->d->daqp;
    int nx = c->n_x, nv = c->n_v, w = nv + 1;
    double *z = s->z;
    for (int i = 0; i < nx; i++) {
        const double *Si = s->S + (size_t)i * w;
        double acc = Si[nv];
        for (int a = 0; a < c->S_last[i]; a++) acc += Si[a] * s->v[a];
        z[i] = acc;
    }
    for (int a = 0; a < nv; a++) z[c->v[a]] = s->v[a];
    for (int k = 0; k < c->n_soft; k++) {
        int row = c->rows[c->soft_row[k]];
        const double *Cr = s->C + (size_t)k * nv;
        double t = 0.0;
        for (int b = 0; b < nv; b++) t += Cr[b] * s->v[b];
        t = s->offset[k] + t / s->scale[k]; /* the row unscaled */
        double kappa = s->kappa[k], omega_ref = s->omega_ref[k];
        if (s->hard[k]) {
            z[c->soft_col[k]] = omega_ref - kappa * s->lam[nv + k] / c->soft_p[k];
        } else {
            double at_ref = t + kappa * omega_ref;
            double move = dmin(dmax(at_ref, s->l[row]), s->u[row]) - at_ref;
            z[c->soft_col[k]] = omega_ref + move / kappa;
        }
    }
}

/* The screened-out rows violated by z beyond the tier, added to DAQP's rows; their count. */
static int add_violated(qp_ws *s, double tolerance) {
    const impc_condensed *c = &s->d->daqp;
    int added = 0, first = s->nW;
    for (int r = 0; r < c->n_rows; r++) {
        if (s->inW[r] >= 0) continue;
        double t = 0.0;
        for (int jj = c->Ix_p[r]; jj < c->Ix_p[r + 1]; jj++) t += s->Ax[c->Ix_a[jj]] * s->z[c->Ix_j[jj]];
        for (int jj = c->Cv_p[r]; jj < c->Cv_p[r + 1]; jj++) t += s->Ax[c->Cv_a[jj]] * s->v[c->Cv_j[jj]];
        int row = c->rows[r];
        if (t < s->l[row] - tolerance || t > s->u[row] + tolerance) {
            s->inW[r] = s->nW;
            s->W[s->nW++] = r;
            s->row_state[r] = 0;
            added++;
        }
    }
    for (int j = first; j < s->nW; j++) build_row(s, j);
    return added;
}

/* DAQP on the condensed QP: solve with the screened rows, add the violated ones, solve again
 * (hot) until none is; a claimed success that misses a row is solved again cold. Returns
 * DAQP's exit flag; v and z hold the answer. */
static int daqp_solve_condensed(qp_ws *s, double tolerance, int *iterations) {
    const impc_condensed *c = &s->d->daqp;
    int nv = c->n_v;
    DAQPResult result;
    result.x = s->v;
    result.lam = s->lam;
    *iterations = 0;
    if (!s->ready) daqp_cold(s);
    for (int cold = 0; cold < 2; cold++) {
        screen_rows(s);
        for (int j = 0; j < s->nW; j++) build_row(s, j);
        int flag = daqp_load(s, UPDATE_Rinv + UPDATE_M + UPDATE_v + UPDATE_d);
        if (flag < 0) return flag;
        for (;;) {
            daqp_solve(&result, &s->work);
            *iterations += result.iter;
            flag = result.exitflag;
            if (flag <= 0) break;
            recover(s);
            int first = s->nW;
            if (add_violated(s, tolerance) == 0) break;
            /* keep the working set: the added rows come after every existing position */
            for (int i = 0; i < nv + first; i++) s->sense[i] = s->work.sense[i] & ~IMMUTABLE;
            for (int j = first; j < s->nW; j++) s->sense[nv + j] &= SOFT;
            s->prob.m = nv + s->nW;
            s->work.m = nv + s->nW;
            flag = update_ldp(UPDATE_M + UPDATE_d + UPDATE_sense, &s->work);
            if (flag < 0) return flag;
            if (activate_constraints(&s->work) < 0) {
                for (int i = 0; i < nv + s->nW; i++) s->sense[i] &= SOFT;
                update_ldp(UPDATE_sense + UPDATE_d, &s->work);
                reset_daqp_workspace(&s->work);
            }
        }
        if (flag <= 0 || !violates(s, tolerance)) {
            if (flag > 0) save_state(s);
            return flag;
        }
        daqp_cold(s); /* an updated workspace can claim success on an infeasible QP */
    }
    return EXIT_INFEASIBLE;
}

/* CheckedSolver._violation_of: worst row violation of z on l <= Az <= u, and the allowance. */
static double violation(qp_ws *s, double tolerance, double *bound, int *worst_row) {
    const impc_qp_def *d = s->d;
    double largest = 0.0, worst = 0.0;
    *worst_row = 0;
    for (int i = 0; i < d->n_con; i++) s->Az[i] = 0.0;
    for (int j = 0; j < d->n_var; j++)
        for (int k = d->A_p[j]; k < d->A_p[j + 1]; k++) s->Az[d->A_i[k]] += s->Ax[k] * s->z[j];
    int nan = 0;
    for (int i = 0; i < d->n_con; i++) {
        double a = s->Az[i];
        double viol = dmax(dmax(s->l[i] - a, a - s->u[i]), 0.0);
        if (isnan(a)) nan = 1;
        largest = dmax(largest, fabs(a));
        if (viol > worst) {
            worst = viol;
            *worst_row = i;
        }
    }
    *bound = RESIDUAL_FACTOR * tolerance * dmax(1.0, largest);
    return nan ? NAN : worst;
}

#ifdef IMPC_WITH_PIQP
/* _PIQPSolver.update and solve (impc_solvers/piqp_.py): the rows gathered into PIQP's blocks,
 * a set-up on the first QP (or after a failed one), an update otherwise. Returns the status. */
static int piqp_run(qp_ws *s, char *raw, int *iterations) {
    const impc_qp_def *d = s->d;
    const impc_split *sp = &d->split;
    const double *Ax = s->Ax, *l = s->l, *u = s->u;
    for (int k = 0; k < sp->Ae_p[d->n_var]; k++) s->Ae_x[k] = Ax[sp->Ae_a[k]];
    for (int k = 0; k < sp->G_p[d->n_var]; k++) s->G_x[k] = Ax[sp->G_a[k]];
    for (int i = 0; i < sp->n_eq; i++) s->b[i] = l[sp->eq_rows[i]];
    for (int i = 0; i < sp->n_ineq; i++) {
        s->h_l[i] = l[sp->ineq_rows[i]];
        s->h_u[i] = u[sp->ineq_rows[i]];
    }
    for (int j = 0; j < d->n_var; j++) {
        s->x_l[j] = -INFINITY;
        s->x_u[j] = INFINITY;
    }
    for (int g = 0; g < sp->n_bound_vars; g++) {
        int stop = g + 1 < sp->n_bound_vars ? sp->bound_start[g + 1] : sp->n_bound;
        double lo = -INFINITY, hi = INFINITY;
        for (int k = sp->bound_start[g]; k < stop; k++) {
            double a = Ax[sp->bound_entry[k]];
            if (a == 0.0) {
                snprintf(raw, RAW_SIZE,
                         "bounds: the only coefficient of row %d became 0; set the solver up again",
                         sp->bound_row[k]);
                return IMPC_QP_SOLVER_ERROR;
            }
            double rl = l[sp->bound_row[k]], ru = u[sp->bound_row[k]];
            lo = dmax(lo, (a < 0 ? ru : rl) / a);
            hi = dmin(hi, (a < 0 ? rl : ru) / a);
        }
        s->x_l[sp->bound_var[g]] = lo;
        s->x_u[sp->bound_var[g]] = hi;
    }
    if (!s->ready || s->piqp == NULL) {
        if (s->piqp != NULL) piqp_cleanup(s->piqp);
        piqp_data_sparse data = {d->n_var, sp->n_eq, sp->n_ineq, &s->P_csc, s->q, &s->Ae_csc,
                                 s->b, &s->G_csc, s->h_l, s->h_u, s->x_l, s->x_u};
        s->piqp = NULL;
        piqp_setup_sparse(&s->piqp, &data, &s->piqp_settings);
        if (s->piqp == NULL) {
            snprintf(raw, RAW_SIZE, "piqp: the set-up failed");
            return IMPC_QP_SOLVER_ERROR;
        }
    } else {
        piqp_update_sparse(s->piqp, NULL, s->q, &s->Ae_csc, s->b, &s->G_csc, s->h_l, s->h_u,
                           s->x_l, s->x_u);
    }
    int status = piqp_solve(s->piqp);
    *iterations = s->piqp->result->info.iter;
    snprintf(raw, RAW_SIZE, "piqp status %d", status);
    if (status == PIQP_SOLVED) {
        memcpy(s->z, s->piqp->result->x, sizeof(double) * d->n_var);
        return IMPC_QP_SOLVED;
    }
    return status == PIQP_MAX_ITER_REACHED    ? IMPC_QP_MAX_ITERATIONS
           : status == PIQP_PRIMAL_INFEASIBLE ? IMPC_QP_INFEASIBLE
           : status == PIQP_DUAL_INFEASIBLE   ? IMPC_QP_DUAL_INFEASIBLE
                                              : IMPC_QP_SOLVER_ERROR;
}
#endif

/* IterativeMPC.solve_qp with the checks: linearize at (Xbar, Ubar), bound the inputs, solve. */
static qp_outcome solve_qp(impc_workspace *ws, const double *x, const double *Xbar,
                           const double *Ubar, const double *lower, const double *upper,
                           int elastic) {
    const impc_model *m = ws->m;
    qp_ws *s = &ws->qp[elastic];
    const impc_qp_def *d = s->d;
    qp_outcome out;
    memset(&out, 0, sizeof out);
    out.residual = NAN;
    double t0 = now();
    qp_data(ws, s, x, Xbar, Ubar, lower, upper);
    double t1 = now();
    int status = IMPC_QP_SOLVER_ERROR, iterations = 0;
    double t_solve0 = t1, t_solve1 = t1;
    if (nonfinite(ws->raw, "q", s->q, d->n_var, 0.0) ||
        nonfinite(ws->raw, "l", s->l, d->n_con, -INFINITY) ||
        nonfinite(ws->raw, "u", s->u, d->n_con, INFINITY) ||
        nonfinite(ws->raw, "Ax", s->Ax, d->nnz_A, 0.0)) {
        status = IMPC_QP_SOLVER_ERROR;
    } else if (d->backend == IMPC_DAQP && condense(s, ws->raw) < 0) {
        status = IMPC_QP_SOLVER_ERROR;
    } else {
        t_solve0 = now();
        if (d->backend == IMPC_PIQP) {
#ifdef IMPC_WITH_PIQP
            status = piqp_run(s, ws->raw, &iterations);
#else
            snprintf(ws->raw, RAW_SIZE, "this library was built without PIQP");
#endif
        } else {
            int flag = daqp_solve_condensed(s, m->tolerance, &iterations);
            status = qp_status(flag);
            snprintf(ws->raw, RAW_SIZE, "daqp exit flag %d", flag);
            if (status == IMPC_QP_SOLVED) recover(s);
        }
        t_solve1 = now();
        if (status == IMPC_QP_SOLVED) {
            char said[RAW_SIZE];
            memcpy(said, ws->raw, RAW_SIZE);
            const char *name = solver_name(d);
            double bound;
            int row;
            double worst = violation(s, m->tolerance, &bound, &row);
            out.residual = worst;
            if (!(worst <= bound)) {
                if (!(worst <= INACCURATE_FACTOR * bound)) {
                    snprintf(ws->raw, RAW_SIZE,
                             "%s reported %s but row %d of the QP is violated by %.3g "
                             "(allowed %.3g)", name, said, row, worst, bound);
                    status = IMPC_QP_SOLVER_ERROR;
                } else {
                    snprintf(ws->raw, RAW_SIZE,
                             "%s reported %s; worst row violated by %.3g (allowed %.3g)", name,
                             said, worst, bound);
                    status = IMPC_QP_INACCURATE;
                }
            }
        }
    }
    double t2 = now();
    out.status = status;
    out.iterations = iterations;
    out.times[IMPC_T_LINEARIZE] = t1 - t0;
    out.times[IMPC_T_UPDATE] = t_solve0 - t1;
    out.times[IMPC_T_SOLVE] = t2 - t_solve0;
    out.times[IMPC_T_SOLVER] = t_solve1 - t_solve0;
    out.times[IMPC_T_TOTAL] = t2 - t0;
    s->ready = status == IMPC_QP_SOLVED;
    int N = m->N, n = m->n, q = m->q;
    if (status != IMPC_QP_SOLVED) {
        for (int i = 0; i < (N + 1) * n; i++) ws->Xqp[i] = NAN;
        for (int i = 0; i < N * q; i++) ws->Uqp[i] = NAN;
        out.model_value = NAN;
        return out;
    }
    /* CFTOC.unpack and objective_value */
    const double *z = s->z + d->z_col;
    memcpy(ws->Xqp, z, sizeof(double) * m->n_state_vars);
    memcpy(ws->Uqp, z + m->n_state_vars, sizeof(double) * m->n_input_vars);
    size_t n_omega = (size_t)m->n_barriers * m->mcbf * N;
    for (size_t i = 0; i < n_omega; i++) ws->omega_qp[i] = NAN;
    for (int k = 0; k < m->n_slack; k++) ws->omega_qp[m->omega_dest[k]] = z[m->omega_src[k]];
    double cost = 0.0;
    for (int i = 0; i < m->z_size; i++) ws->md[i] = z[i] - ws->z_ref[i];
    for (int i = 0; i < m->z_size; i++) ws->mWd[i] = 0.0;
    for (int j = 0; j < m->z_size; j++)
        for (int k = m->W_p[j]; k < m->W_p[j + 1]; k++) ws->mWd[m->W_i[k]] += m->W_x[k] * ws->md[j];
    for (int i = 0; i < m->z_size; i++) cost += ws->md[i] * ws->mWd[i];
    double elastic_sum = 0.0, elastic_max = 0.0;
    for (int i = 0; i < d->e_size; i++) {
        double e = s->z[d->e_col + i];
        elastic_sum += e;
        elastic_max = dmax(elastic_max, e);
    }
    out.model_value = cost + d->elastic_weight * elastic_sum;
    out.elastic_max = elastic_max;
    return out;
}

/* ------------------------------------------------------------------ the merit */

/* Merit.__call__ (control/iteration.py): phi(U) and the rollout X(U) into X. */
static double merit(impc_workspace *ws, const double *x0, const double *U, double *X) {
    const impc_model *m = ws->m;
    int N = m->N, n = m->n, q = m->q;
    rollout(ws, x0, U, X);
    double viol = 0.0;
    for (int k = 1; k <= N; k++)
        for (int i = 0; i < n; i++) {
            double xi = X[(size_t)k * n + i];
            if (isfinite(m->x_lower[i])) viol += dmax(m->x_lower[i] - xi, 0.0);
            if (isfinite(m->x_upper[i])) viol += dmax(xi - m->x_upper[i], 0.0);
        }
    double *z = ws->mz;
    memcpy(z, X, sizeof(double) * m->n_state_vars);
    memcpy(z + m->n_state_vars, U, sizeof(double) * (size_t)N * q);
    double *slack = z + m->n_state_vars + m->n_input_vars;
    for (int b = 0; b < m->n_barriers; b++) {
        const double *pb = barrier_parameters(ws, b);
        for (int k = 0; k <= N; k++) {
            const double *in[3] = {X + (size_t)k * n, &ws->times[k], pb};
            double *out[1] = {&ws->psi[k]};
            call(ws, m->psi[b], in, 3, out, 1);
        }
        for (int r = 0; r < m->merit_rows; r++) {
            const double *Tr = m->T + (size_t)r * (N + 1);
            double t = 0.0;
            for (int k = 0; k <= N; k++) t += Tr[k] * ws->psi[k];
            double a = ws->psi[0] * m->w[r], omega = m->omega_ref;
            if (a > 0)
                omega = dmin(m->omega_ref, t / a);
            else if (a < 0)
                omega = dmax(m->omega_ref, t / a);
            else
                viol += dmax(-t, 0.0);
            slack[(size_t)b * m->merit_rows + r] = omega;
        }
    }
    double phi = 0.0;
    for (int i = 0; i < m->z_size; i++) ws->md[i] = z[i] - ws->z_ref[i];
    for (int i = 0; i < m->z_size; i++) ws->mWd[i] = 0.0;
    for (int j = 0; j < m->z_size; j++)
        for (int k = m->W_p[j]; k < m->W_p[j + 1]; k++) ws->mWd[m->W_i[k]] += m->W_x[k] * ws->md[j];
    for (int i = 0; i < m->z_size; i++) phi += ws->md[i] * ws->mWd[i];
    return phi + m->penalty * viol;
}

double impc_merit(impc_workspace *ws, const double *x, const double *U) {
    return merit(ws, x, U, ws->Xalpha);
}

/* ------------------------------------------------------------------ the schemes */

static double norm2(const double *a, const double *b, int size) {
    double acc = 0.0;
    for (int i = 0; i < size; i++) {
        double d = b == NULL ? a[i] : a[i] - b[i];
        acc += d * d;
    }
    return sqrt(acc);
}

/* ConvergenceConfig.converged */
static int converged(const impc_model *m, double delta, double nominal, int size) {
    double rel = delta / dmax(nominal, 1e-300);
    if (!m->policy_reference) return delta < m->conv_abs || rel < m->conv_rel;
    return rel <= m->conv_rel && delta / sqrt((double)size) <= m->conv_abs;
}

static const char *qp_status_name(int status) {
    static const char *names[] = {"solved", "solved_inaccurate", "infeasible",
                                  "dual_infeasible", "max_iterations", "solver_error"};
    return names[status];
}

static void record(impc_workspace *ws, const qp_outcome *out, double extra) {
    if (ws->n_qp >= ws->m->max_iterations) return;
    double *row = ws->rows + (size_t)ws->n_qp * IMPC_T_COLS;
    memcpy(row, out->times, sizeof out->times);
    row[IMPC_T_TOTAL] += extra;
    ws->qp_iterations[ws->n_qp] = out->iterations;
    ws->n_qp++;
}

/* IterationRun.fail */
static void fail(impc_workspace *ws, const qp_outcome *out) {
    ws->status = out->status == IMPC_QP_INFEASIBLE    ? IMPC_INFEASIBLE
                 : out->status == IMPC_QP_INACCURATE ? IMPC_INACCURATE
                                                     : IMPC_SOLVER_ERROR;
    snprintf(ws->message, MESSAGE_SIZE, "%s reported %s (%s)", solver_name(ws->qp[0].d),
             qp_status_name(out->status), ws->raw);
}

static void keep_iterate(impc_workspace *ws, const double *X) {
    const impc_model *m = ws->m;
    if (!ws->record || ws->n_iterates >= m->max_iterations) return;
    memcpy(ws->iterates + (size_t)ws->n_iterates * m->n_state_vars, X,
           sizeof(double) * m->n_state_vars);
    ws->n_iterates++;
}

/* FullStep.run */
static void full_step(impc_workspace *ws, const double *x, int budget) {
    const impc_model *m = ws->m;
    int n_xs = m->n_state_vars, n_us = m->n_input_vars;
    for (int it = 0; it < budget; it++) {
        qp_outcome out = solve_qp(ws, x, ws->Xbar, ws->Ubar, ws->lo_box, ws->hi_box, 0);
        record(ws, &out, 0.0);
        if (out.status != IMPC_QP_SOLVED) {
            fail(ws, &out);
            break;
        }
        memcpy(ws->omega, ws->omega_qp, sizeof(double) * m->n_barriers * m->mcbf * m->N);
        double delta = norm2(ws->Xqp, ws->Xbar, n_xs);
        ws->errors[ws->n_errors++] = delta;
        int done = converged(m, delta, norm2(ws->Xbar, NULL, n_xs), n_xs);
        double a = m->damping;
        for (int i = 0; i < n_xs; i++) ws->Xbar[i] = a < 1.0 ? ws->Xbar[i] + a * (ws->Xqp[i] - ws->Xbar[i]) : ws->Xqp[i];
        for (int i = 0; i < n_us; i++) ws->Ubar[i] = a < 1.0 ? ws->Ubar[i] + a * (ws->Uqp[i] - ws->Ubar[i]) : ws->Uqp[i];
        keep_iterate(ws, ws->Xbar);
        if (done) {
            ws->status = IMPC_CONVERGED;
            break;
        }
    }
}

/* TrustRegion.run */
static void trust_region(impc_workspace *ws, const double *x, int budget) {
    const impc_model *m = ws->m;
    int n_xs = m->n_state_vars, n_us = m->n_input_vars, N = m->N, n = m->n;
    double start = now();
    for (int i = 0; i < n_us; i++) ws->Ubar[i] = dmin(dmax(ws->Ubar[i], ws->lo_box[i]), ws->hi_box[i]);
    double phi = merit(ws, x, ws->Ubar, ws->Xbar);
    double extra = now() - start;
    double radius = m->radius, slack = 0.0, residual = NAN;
    int elastic = 0;
    for (int it = 0; it < budget; it++) {
        for (int i = 0; i < n_us; i++) {
            ws->lower[i] = dmax(ws->lo_box[i], ws->Ubar[i] - radius);
            ws->upper[i] = dmin(ws->hi_box[i], ws->Ubar[i] + radius);
        }
        qp_outcome out = solve_qp(ws, x, ws->Xbar, ws->Ubar, ws->lower, ws->upper, elastic);
        if (out.status != IMPC_QP_SOLVED) {
            record(ws, &out, extra);
            extra = 0.0;
            if (out.status == IMPC_QP_INFEASIBLE && m->has_elastic && !elastic) {
                elastic = 1;
                continue;
            }
            if (out.status == IMPC_QP_INFEASIBLE && radius < m->max_radius) {
                radius = m->max_radius;
                continue;
            }
            fail(ws, &out);
            break;
        }
        start = now();
        if (elastic) {
            slack = out.elastic_max;
            residual = out.residual;
        }
        double trial = merit(ws, x, ws->Uqp, ws->Xtrial);
        double predicted = phi - out.model_value, actual = phi - trial;
        double step = 0.0;
        for (int i = 0; i < n_us; i++) step = dmax(step, fabs(ws->Uqp[i] - ws->Ubar[i]));
        double delta = norm2(ws->Xqp, ws->Xbar, n_xs);
        double enough = dmax(PRED_TOL * dmax(1.0, fabs(phi)), m->decrease * fabs(phi));
        int done = predicted <= enough || converged(m, delta, norm2(ws->Xbar, NULL, n_xs), n_xs);
        double ratio = predicted > 0 ? actual / predicted : 0.0;
        double fraction = ratio >= m->accept ? 1.0 : 0.0;
        double alpha = 1.0;
        int backtracks = (predicted > 0 && fraction == 0.0) ? m->backtracks : 0;
        for (int bt = 0; bt < backtracks; bt++) {
            alpha *= 0.5;
            for (int i = 0; i < n_us; i++) ws->Ualpha[i] = ws->Ubar[i] + alpha * (ws->Uqp[i] - ws->Ubar[i]);
            double trial_alpha = merit(ws, x, ws->Ualpha, ws->Xalpha);
            if (phi - trial_alpha >= m->accept * alpha * predicted) {
                fraction = alpha;
                trial = trial_alpha;
                memcpy(ws->Xtrial, ws->Xalpha, sizeof(double) * n_xs);
                break;
            }
        }
        if (predicted > 0 && fraction > 0.0) {
            for (int i = 0; i < n_us; i++)
                ws->Ubar[i] = fraction == 1.0 ? ws->Uqp[i] : ws->Ubar[i] + fraction * (ws->Uqp[i] - ws->Ubar[i]);
            memcpy(ws->Xbar, ws->Xtrial, sizeof(double) * n_xs);
            phi = trial;
            memcpy(ws->omega, ws->omega_qp, sizeof(double) * m->n_barriers * m->mcbf * N);
            keep_iterate(ws, ws->Xbar);
        }
        if (fraction < 1.0)
            radius = fraction == 0.0 ? m->shrink * step : fraction * step;
        else if (ratio > m->expand)
            radius = dmin(m->max_radius, dmax(radius, m->grow * step));
        ws->errors[ws->n_errors++] = delta;
        record(ws, &out, extra + now() - start);
        extra = 0.0;
        if (done) {
            ws->status = IMPC_CONVERGED;
            break;
        }
        if (radius < MIN_RADIUS) {
            snprintf(ws->message, MESSAGE_SIZE,
                     "trust region collapsed (Δ < %g) before convergence", MIN_RADIUS);
            break;
        }
    }
    int applied = ws->status == IMPC_CONVERGED || ws->status == IMPC_MAX_ITERATIONS;
    if (elastic && applied) {
        double worst = 0.0;
        for (int k = 1; k <= N; k++)
            for (int i = 0; i < n; i++) {
                worst = dmax(worst, m->x_lower[i] - ws->Xbar[(size_t)k * n + i]);
                worst = dmax(worst, ws->Xbar[(size_t)k * n + i] - m->x_upper[i]);
            }
        double accuracy = dmax(m->tolerance * m->box_scale, isnan(residual) ? 0.0 : residual);
        double bound = VERDICT_MARGIN * accuracy;
        if (slack > bound && worst > bound) {
            ws->status = IMPC_INFEASIBLE;
            snprintf(ws->message, MESSAGE_SIZE,
                     "the plan's rollout leaves the state box by %.3g, its QP's elastic slack "
                     "is %.3g, both > %.3g (%g× the QP's accuracy %.3g): no input keeps the box",
                     worst, slack, bound, VERDICT_MARGIN, accuracy);
        }
    }
}

/* ------------------------------------------------------------------ the step */

static void run_scheme(impc_workspace *ws, const double *x, int budget) {
    const impc_model *m = ws->m;
    ws->status = IMPC_MAX_ITERATIONS;
    ws->n_qp = ws->n_errors = ws->n_iterates = 0;
    ws->message[0] = '\0';
    ws->raw[0] = '\0';
    for (size_t i = 0; i < (size_t)m->n_barriers * m->mcbf * m->N; i++) ws->omega[i] = NAN;
    if (m->trust_region)
        trust_region(ws, x, budget);
    else
        full_step(ws, x, budget);
}

static void fill(impc_workspace *ws, impc_result *res) {
    const impc_model *m = ws->m;
    memcpy(ws->X_out, ws->Xbar, sizeof(double) * m->n_state_vars);
    memcpy(ws->U_out, ws->Ubar, sizeof(double) * m->n_input_vars);
    memcpy(ws->omega_out, ws->omega, sizeof(double) * m->n_barriers * m->mcbf * m->N);
    if (res == NULL) return;
    res->status = ws->status;
    res->applied = ws->status == IMPC_CONVERGED || ws->status == IMPC_MAX_ITERATIONS;
    res->n_qp = ws->n_qp;
    res->n_errors = ws->n_errors;
    res->n_iterates = ws->n_iterates;
    res->projection = ws->projection;
    res->time_s = ws->time_s;
    res->u = ws->u_out;
    res->X = ws->X_out;
    res->U = ws->U_out;
    res->omega = ws->omega_out;
    res->rows = ws->rows;
    res->qp_iterations = ws->qp_iterations;
    res->errors = ws->errors;
    res->iterates = ws->iterates;
    res->raw = ws->raw;
    res->message = ws->message;
}

int impc_step(impc_workspace *ws, const double *x, double t, const double *p, double *u,
              impc_result *res) {
    const impc_model *m = ws->m;
    double t_start = now();
    int N = m->N, q = m->q;
    set_time(ws, t, p);
    int first = !ws->have_prev;
    /* IterativeMPC.initial_guess: U = 0 at the first step, else the shifted previous plan */
    if (first) {
        memset(ws->Ubar, 0, sizeof(double) * N * q);
    } else {
        memcpy(ws->Ubar, ws->U_prev + q, sizeof(double) * (N - 1) * q);
        memcpy(ws->Ubar + (size_t)(N - 1) * q, ws->U_prev + (size_t)(N - 1) * q, sizeof(double) * q);
    }
    rollout(ws, x, ws->Ubar, ws->Xbar);
    int budget = (first || m->qps_per_step == 0) ? m->max_iterations
                 : (m->qps_per_step < m->max_iterations ? m->qps_per_step : m->max_iterations);
    run_scheme(ws, x, budget);
    if (ws->status == IMPC_MAX_ITERATIONS && budget < m->max_iterations && ws->message[0] == '\0')
        snprintf(ws->message, MESSAGE_SIZE, "real-time iteration: %d QP(s) per step", m->qps_per_step);
    int applied = ws->status == IMPC_CONVERGED || ws->status == IMPC_MAX_ITERATIONS;
    ws->projection = 0.0;
    for (int i = 0; i < q; i++) {
        if (!applied) {
            ws->u_out[i] = NAN;
            continue;
        }
        double v = ws->Ubar[i], proj = dmin(dmax(v, m->u_lower[i]), m->u_upper[i]);
        ws->u_out[i] = proj;
        if (isfinite(fabs(proj - v))) ws->projection = dmax(ws->projection, fabs(proj - v));
    }
    if (applied) memcpy(ws->U_prev, ws->Ubar, sizeof(double) * N * q);
    ws->have_prev = applied;
    ws->time_s = now() - t_start;
    if (u != NULL) memcpy(u, ws->u_out, sizeof(double) * q);
    fill(ws, res);
    return ws->status;
}

int impc_run_from(impc_workspace *ws, const double *x, const double *U0, int budget,
                  impc_result *res) {
    const impc_model *m = ws->m;
    double t_start = now();
    memcpy(ws->Ubar, U0, sizeof(double) * m->n_input_vars);
    rollout(ws, x, ws->Ubar, ws->Xbar);
    run_scheme(ws, x, budget);
    ws->projection = 0.0;
    ws->time_s = now() - t_start;
    fill(ws, res);
    return ws->status;
}

void impc_set_previous(impc_workspace *ws, const double *U) {
    ws->have_prev = U != NULL;
    if (U != NULL) memcpy(ws->U_prev, U, sizeof(double) * ws->m->n_input_vars);
}

int impc_solve_qp(impc_workspace *ws, int elastic, const double *x, const double *Xbar,
                  const double *Ubar, const double *lower, const double *upper, double *Ax,
                  double *q, double *l, double *u, double *z, double *value) {
    qp_outcome out = solve_qp(ws, x, Xbar, Ubar, lower, upper, elastic);
    const qp_ws *s = &ws->qp[elastic];
    const impc_qp_def *d = s->d;
    if (Ax != NULL) memcpy(Ax, s->Ax, sizeof(double) * d->nnz_A);
    if (q != NULL) memcpy(q, s->q, sizeof(double) * d->n_var);
    if (l != NULL) memcpy(l, s->l, sizeof(double) * d->n_con);
    if (u != NULL) memcpy(u, s->u, sizeof(double) * d->n_con);
    if (z != NULL) memcpy(z, s->z, sizeof(double) * d->n_var);
    if (value != NULL) *value = out.model_value;
    return out.status;
}

/* The condensed QP of the last solve_qp (tests): H (n_v, n_v), f, C (rows, n_v), bounds. */
void impc_condensed_data(impc_workspace *ws, int elastic, double *H, double *f, double *C,
                         double *bu, double *bl, int *sense, double *v) {
    const qp_ws *s = &ws->qp[elastic];
    const impc_condensed *c = &s->d->daqp;
    int nv = c->n_v, m = nv + c->n_rows;
    memcpy(H, s->H, sizeof(double) * nv * nv);
    memcpy(f, s->f, sizeof(double) * nv);
    memcpy(C, s->C, sizeof(double) * c->n_rows * nv);
    memcpy(bu, s->bu, sizeof(double) * m);
    memcpy(bl, s->bl, sizeof(double) * m);
    memcpy(sense, s->sense, sizeof(int) * m);
    memcpy(v, s->v, sizeof(double) * nv);
}

void impc_views(impc_workspace *ws, impc_result *res) {
    ws->status = IMPC_MAX_ITERATIONS;
    fill(ws, res);
}
