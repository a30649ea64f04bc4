/* impc: Algorithm 1 (iMPC-DHOCBF) for one spec, as generated C.
 *
 * A controller is the constant definition of its problem (impc_model.c, generated from the
 * spec) and a workspace allocated once by impc_init. impc_step runs one time step: the
 * iteration of linearized CFTOCs (Eq. (16)) to convergence or its budget, as the Python
 * controller does, and returns the input to apply. impc_step allocates nothing.
 */
#ifndef IMPC_H
#define IMPC_H

#ifdef __cplusplus
extern "C" {
#endif

/* Step statuses (StepStatus in Python). */
enum {
    IMPC_CONVERGED = 0,
    IMPC_MAX_ITERATIONS = 1,
    IMPC_INFEASIBLE = 2,
    IMPC_INACCURATE = 3,
    IMPC_SOLVER_ERROR = 4
};

/* QP statuses (QPStatus in Python). */
enum {
    IMPC_QP_SOLVED = 0,
    IMPC_QP_INACCURATE = 1,
    IMPC_QP_INFEASIBLE = 2,
    IMPC_QP_DUAL_INFEASIBLE = 3,
    IMPC_QP_MAX_ITERATIONS = 4,
    IMPC_QP_SOLVER_ERROR = 5
};

/* Columns of one row of impc_result.rows: seconds per QP. */
enum { IMPC_T_LINEARIZE = 0, IMPC_T_UPDATE, IMPC_T_SOLVE, IMPC_T_SOLVER, IMPC_T_TOTAL, IMPC_T_COLS };

typedef struct impc_workspace impc_workspace;

/* What one step returns; every array lives in the workspace until the next call. */
typedef struct {
    int status;             /* IMPC_CONVERGED ... */
    int applied;            /* whether u is an input to apply */
    int n_qp;               /* QPs solved */
    int n_errors;           /* entries of errors */
    int n_iterates;         /* entries of iterates (when recording) */
    double projection;      /* max |u - U[0]|: the plan's first input projected on the box */
    double time_s;          /* wall time of the step inside C */
    const double *u;        /* (q,) NaN unless applied */
    const double *X;        /* (N+1, n) the plan */
    const double *U;        /* (N, q) */
    const double *omega;    /* (n_barriers, m_cbf, N), NaN where absent */
    const double *rows;     /* (n_qp, IMPC_T_COLS) */
    const int *qp_iterations; /* (n_qp,) */
    const double *errors;   /* (n_errors,) ||X* - Xbar|| per solved QP */
    const double *iterates; /* (n_iterates, N+1, n) */
    const char *raw;        /* the last QP's solver status, as the solver said it */
    const char *message;    /* why the step ended as it did ("" when converged) */
} impc_result;

/* Sizes of the controller's problem. */
typedef struct {
    int n, q, horizon, n_barriers, mcbf, n_parameters, max_iterations;
    double dt;
} impc_sizes;

impc_sizes impc_problem_sizes(void);

/* A controller (NULL when out of memory). record_iterates keeps X of every iteration. */
impc_workspace *impc_init(int record_iterates);
void impc_free(impc_workspace *ws);

/* res's pointers to the workspace's result arrays (they stay where they are). */
void impc_views(impc_workspace *ws, impc_result *res);

/* Forget the previous step (the next step starts from U = 0, as a new controller's). */
void impc_reset(impc_workspace *ws);

/* One time step from state x (n,) at time t (s) with run-time parameters p (n_parameters,;
 * NULL: their defaults). Writes the input to apply into u (q,) (NaN unless applied) and
 * returns the status; res (may be NULL) receives everything else. */
int impc_step(impc_workspace *ws, const double *x, double t, const double *p, double *u,
              impc_result *res);

/* The scheme from the initial inputs U0 (N, q) for at most budget QPs, at the time and
 * parameters of the last impc_step (no warm start is read or kept): the escape's multi-start. */
int impc_run_from(impc_workspace *ws, const double *x, const double *U0, int budget,
                  impc_result *res);

/* The trust region's merit of the plan U (N, q) from x at the last step's time. */
double impc_merit(impc_workspace *ws, const double *x, const double *U);

/* Keep U (N, q) as the previous plan (NULL: none), whose shift the next step starts from. */
void impc_set_previous(impc_workspace *ws, const double *U);

/* One linearize-and-solve of Eq. (16) at (Xbar, Ubar) with the inputs bounded by lower,
 * upper (N, q), the hard (elastic 0) or elastic box, at the last step's time: the QP's data
 * (A.x, q, l, u) and solution z are written when the pointers are not NULL. Returns the QP
 * status; *value receives the QP's cost (Eq. (16a) plus the elastic price). For tests. */
int impc_solve_qp(impc_workspace *ws, int elastic, const double *x, const double *Xbar,
                  const double *Ubar, const double *lower, const double *upper, double *Ax,
                  double *q, double *l, double *u, double *z, double *value);

/* The true next state f(x, u) of the spec's model (n,), for a plant in C. */
void impc_plant(impc_workspace *ws, const double *x, const double *u, double *x_next);

#ifdef __cplusplus
}
#endif

#endif
