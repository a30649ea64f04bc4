/* The constant definition of one controller, filled by the generated impc_model.c.
 *
 * Every array is row-major (C order), as NumPy's: X (N+1, n), U (N, q). Matrices are CSC
 * (p: column pointers, i: row indices, x: values) or CSR (p: row pointers, j: columns) as
 * named. Indices are 0-based.
 */
#ifndef IMPC_DEF_H
#define IMPC_DEF_H

/* A CasADi-generated function: eval(arg, res, iw, w, mem). */
typedef int (*impc_casadi_fn)(const double **arg, double **res, int *iw, double *w, int mem);

/* The condensed QP of one CFTOC for DAQP: the states eliminated through the equality rows,
 * single-entry rows as bounds of the kept variables v, the slacks of single rows as soft rows
 * (the Python DAQP plugin's formulation, impc_solvers/daqp_.py). */
typedef struct {
    int n_x;                     /* states (equality rows first, unit lower-triangular block) */
    int n_v;                     /* kept variables */
    const int *v;                /* (n_v,) their columns in z */
    /* E_x strictly below its diagonal, CSR over the states: rows i, columns j < i, entries of A */
    const int *E_p, *E_j, *E_a;  /* E_p (n_x+1), E_j/E_a (nnz): E_a an index into A.x */
    /* rhs = [-E_v | l_eq]: the kept variables' entries of the equality rows */
    int n_Ev; const int *Ev_row, *Ev_col, *Ev_a; /* row in states, column in v, entry of A */
    const int *S_last;           /* (n_x,) row i of S is zero from column S_last[i] on */
    /* cost: P_xx diagonal or CSC over the states, P_xv (states x v) CSC, P_vv dense */
    int P_xx_diagonal;
    const double *p_xx;          /* (n_x,) when diagonal */
    const int *Pxx_p, *Pxx_i; const double *Pxx_x;   /* else CSC (n_x x n_x), symmetric full */
    const int *Pxv_p, *Pxv_i; const double *Pxv_x;   /* CSC (n_x x n_v), may be empty */
    const double *P_vv;          /* (n_v, n_v) */
    /* simple bounds of v from single-entry inequality rows, grouped by variable */
    int n_bound; const int *bound_entry, *bound_row; /* entry of A, its row */
    int n_bound_vars; const int *bound_var, *bound_start; /* position in v, first of its rows */
    /* the other inequality rows ("kept"): their v entries and state entries */
    int n_rows; const int *rows;          /* (n_rows,) rows of l <= Az <= u */
    const int *Cv_p, *Cv_j, *Cv_a;        /* CSR (n_rows x n_v): position in v, entry of A */
    const int *Ix_p, *Ix_j, *Ix_a;        /* CSR (n_rows x n_x): column, entry of A */
    /* soft rows: a slack of one row each */
    int n_soft; const int *soft_col, *soft_row, *soft_a; /* column in z, position in rows, kappa */
    const double *soft_p;                 /* (n_soft,) its curvature */
    double eps_prox;             /* DAQP's proximal weight (> 0 when H is only semidefinite) */
} impc_condensed;

/* The rows split as a sparse interior-point solver takes them (PIQP): A_e z = b,
 * h_l <= G z <= h_u, x_l <= z <= x_u from the single-entry rows. */
typedef struct {
    int n_eq, n_ineq;
    const int *eq_rows, *ineq_rows;
    const int *Ae_p, *Ae_i, *Ae_a;   /* CSC (n_eq x n_var): entries of A */
    const int *G_p, *G_i, *G_a;      /* CSC (n_ineq x n_var) */
    int n_bound; const int *bound_entry, *bound_row;
    int n_bound_vars; const int *bound_var, *bound_start;
} impc_split;

/* The QP solver of a CFTOC. */
enum { IMPC_DAQP = 0, IMPC_PIQP = 1 };

/* One CFTOC (Eq. (16)) with its fixed sparsity: the hard state box, or the elastic one. */
typedef struct {
    int n_var, n_con, n_eq, nnz_A;
    const int *A_p, *A_i;        /* CSC pattern of A (n_con x n_var) */
    const int *P_p, *P_i; const double *P_x;  /* upper triangle of P, CSC */
    int q_varies; const double *q_fixed;      /* q when no parameter enters it */
    /* theta -> (A.x, q, l, u_eq) = M theta, M CSR (map_rows x theta_size) */
    int theta_size, map_rows;
    const int *M_p, *M_j; const double *M_x;
    const double *theta0;        /* constant entries (CVXPY's trailing 1) */
    int off_x0, off_a, off_b, off_r, off_ulo, off_uhi, off_zr;   /* -1: absent */
    const int *off_G, *off_e, *off_h0;   /* per barrier */
    const int *ulo_mask, *uhi_mask;      /* (q,) inputs with a lower / upper row */
    int z_col;                   /* where z starts in the solver's vector */
    int e_col, e_size;           /* the elastic slacks s (N x boxed states); e_size 0 if none */
    double elastic_weight;
    int backend;                 /* IMPC_DAQP or IMPC_PIQP */
    impc_condensed daqp;
    impc_split split;
} impc_qp_def;

typedef struct {
    int n, q, N, n_barriers, mcbf, n_p;
    double dt;
    int nnz_a, nnz_b;            /* structural nonzeros of A_k, B_k per stage */
    const double *x_lower, *x_upper, *u_lower, *u_upper;   /* +-inf where unbounded */
    /* barriers */
    const int *bar_L, *bar_index_start, *bar_index;  /* position dims, into bar_index */
    const int *bar_own_world;    /* 1: the model's parameters; 0: its own defaults */
    const double *bar_defaults;  /* concatenated defaults of barriers with their own world */
    const int *bar_defaults_start;
    /* the layout of z = [X, U, omega] */
    int n_state_vars, n_input_vars, n_slack, z_size;
    const int *omega_dest, *omega_src;   /* (n_slack,) flat omega index, index into z */
    /* cost (z - z_r)' W (z - z_r): W CSC over z, and z_r with a constant reference */
    const int *W_p, *W_i; const double *W_x;
    const double *z_ref;
    int reference_varies;
    /* merit rows of one barrier (Eq. (14) stacked over the orders): T (rows x N+1), w (rows) */
    int merit_rows; const double *T, *w;
    double omega_ref;
    const double *p_defaults;    /* (n_p,) */
    /* the scheme */
    int trust_region;            /* 0: FullStep */
    double damping;
    int policy_reference;        /* 0: paper (or), 1: reference (and, RMS) */
    double conv_abs, conv_rel;
    int max_iterations, qps_per_step;   /* qps_per_step 0: none */
    double radius, max_radius, accept, expand, shrink, grow, decrease;
    int backtracks;
    int has_elastic;
    double penalty;              /* the merit's price of a box violation */
    double tolerance;            /* the tier's (the QPs' feasibility tolerance) */
    double box_scale;            /* 1 + max |finite state bound| */
    int iter_limit;              /* DAQP's */
    const impc_qp_def *hard, *elastic;
    /* generated functions and their work sizes */
    impc_casadi_fn f, stage, reference;
    const impc_casadi_fn *plane, *psi;   /* per barrier */
    int sz_arg, sz_res, sz_iw, sz_w;
} impc_model;

extern const impc_model IMPC_MODEL;

#endif
