/* PIQP 0.6's C interface, as the CasADi wheel's libpiqpc exports it: only what the generated
 * controller calls. The layouts follow PIQP's ABI (checked by tests/control/test_generated.py
 * against piqp_set_default_settings_sparse's defaults). */
#ifndef IMPC_PIQP_H
#define IMPC_PIQP_H

typedef double piqp_float;
typedef int piqp_int;

typedef struct {
    piqp_int m, n, nnz;
    piqp_int *p, *i;
    piqp_float *x;
} piqp_csc;

typedef struct {
    piqp_int n, p, m;
    piqp_csc *P;
    piqp_float *c;
    piqp_csc *A;
    piqp_float *b;
    piqp_csc *G;
    piqp_float *h_l, *h_u, *x_l, *x_u;
} piqp_data_sparse;

typedef enum { PIQP_KKT_DENSE_CHOLESKY, PIQP_KKT_SPARSE_LDLT } piqp_kkt_solver;

typedef struct {
    piqp_float rho_init, delta_init, eps_abs, eps_rel;
    piqp_int check_duality_gap;
    piqp_float eps_duality_gap_abs, eps_duality_gap_rel, infeasibility_threshold;
    piqp_float reg_lower_limit, reg_finetune_lower_limit;
    piqp_int reg_finetune_primal_update_threshold, reg_finetune_dual_update_threshold;
    piqp_int max_iter, max_factor_retires;
    piqp_int preconditioner_scale_cost, preconditioner_reuse_on_update, preconditioner_iter;
    piqp_float tau;
    piqp_kkt_solver kkt_solver;
    piqp_int iterative_refinement_always_enabled;
    piqp_float iterative_refinement_eps_abs, iterative_refinement_eps_rel;
    piqp_int iterative_refinement_max_iter;
    piqp_float iterative_refinement_min_improvement_rate;
    piqp_float iterative_refinement_static_regularization_eps;
    piqp_float iterative_refinement_static_regularization_rel;
    piqp_int verbose, compute_timings;
} piqp_settings;

enum {
    PIQP_SOLVED = 1,
    PIQP_MAX_ITER_REACHED = -1,
    PIQP_PRIMAL_INFEASIBLE = -2,
    PIQP_DUAL_INFEASIBLE = -3
};

typedef struct {
    int status;
    piqp_int iter;
    piqp_float rho, delta, mu, sigma, primal_step, dual_step;
    piqp_float primal_res, primal_res_rel, dual_res, dual_res_rel;
    piqp_float primal_res_reg, primal_res_reg_rel, dual_res_reg, dual_res_reg_rel;
    piqp_float primal_prox_inf, dual_prox_inf, prev_primal_res, prev_dual_res;
    piqp_float primal_obj, dual_obj, duality_gap, duality_gap_rel;
    piqp_int factor_retires;
    piqp_float reg_limit;
    piqp_int no_primal_update, no_dual_update;
    piqp_float setup_time, update_time, solve_time, kkt_factor_time, kkt_solve_time, run_time;
} piqp_info;

typedef struct {
    const piqp_float *x, *y, *z_l, *z_u, *z_bl, *z_bu, *s_l, *s_u, *s_bl, *s_bu;
    piqp_info info;
} piqp_result;

typedef struct {
    void *solver_handle;
    piqp_int is_dense, n, p, m;
    piqp_result *result;
} piqp_workspace;

void piqp_set_default_settings_sparse(piqp_settings *settings);
void piqp_setup_sparse(piqp_workspace **workspace, const piqp_data_sparse *data,
                       const piqp_settings *settings);
void piqp_update_sparse(piqp_workspace *workspace, piqp_csc *P, piqp_float *c, piqp_csc *A,
                        piqp_float *b, piqp_csc *G, piqp_float *h_l, piqp_float *h_u,
                        piqp_float *x_l, piqp_float *x_u);
int piqp_solve(piqp_workspace *workspace);
void piqp_cleanup(piqp_workspace *workspace);

#endif
