"""C source of the RTI's QP path: HPIPM's OCP-QP interface with a persistent workspace.

Compiled with the project's C compiler against the HPIPM and BLASFEO libraries that
the CasADi wheel ships (:mod:`spinectl.mpc._hpipm`), in one library together with
the CasADi-generated code of the RTI's feedback and preparation Functions.

The QP is the one CasADi's ``conic`` gets (the nonzeros of the preparation's ``H``
and ``A`` and the feedback's ``g``, ``ba``, bounds); ``spc_qp_solve`` scatters them
straight into HPIPM's stage-wise blocks by index maps computed once in Python:
``dst[i]`` is where nonzero i goes in the block buffer (-1: not a block entry, e.g.
the -I of the dynamics), ``mul[i]`` the factor it is multiplied by (the dynamics rows
are divided by the scale of the next state, so that x_k+1 = A x_k + B u_k + b).
"""

SOURCE = r"""
#include <stdlib.h>
#include <string.h>
#include <hpipm_d_ocp_qp_dim.h>
#include <hpipm_d_ocp_qp.h>
#include <hpipm_d_ocp_qp_sol.h>
#include <hpipm_d_ocp_qp_ipm.h>

typedef struct {
    int N, nx, nu, nw, nh, na;
    int *nxs, *nus, *nbx, *nbu, *ng, *ns;
    struct d_ocp_qp_dim dim;
    struct d_ocp_qp qp;
    struct d_ocp_qp_sol sol;
    struct d_ocp_qp_ipm_arg arg;
    struct d_ocp_qp_ipm_ws ws;
    void *mem[5];
    /* dense stage-wise data, column major, and the pointer arrays set_all takes */
    double *blk, *vec;
    double **A, **B, **b, **Q, **S, **R, **q, **r, **lbx, **ubx, **lbu, **ubu, **u, **x;
    int **idxbx, **idxbu, *idx;
    /* index maps: nonzeros of H, A -> blk; entries of w (g, bounds) -> vec (q/r), and
       the offset of the bounds' copy in vec */
    int *h_dst, *a_dst, *w_dst, *w_sol, nvec;
    double *a_mul, *b_mul;
    /* scratch of spc_qp_gain: Lr_0 (nu x nu), P_1 (nx x nx), B_0' P_1 (nu x nx) */
    double *lr, *p1, *bp;
    /* soft bounds: the first nsx states of stages 1..N, slack weights Z (quadratic) and
       z (linear), the same on both sides; slacks >= 0 */
    int nsx, **idxs, **idxs_rev, *sidx, *srev;
    double **Zl, **zl, **ls, *szz;
} spc_qp;

static void *zalloc(size_t n) { void *p = calloc(1, n > 0 ? n : 1); return p; }

/* w = [u_0, x_1, u_1, ..., x_N]: stage 0 has no state, stage N no input. */
spc_qp *spc_qp_new(int N, int nx, int nu, int nh, int na, const int *h_dst, const int *a_dst,
                   const double *a_mul, const double *b_mul, int mode, int iter_max,
                   double mu0, double tol_stat, double tol_eq, double tol_ineq,
                   double tol_comp, int warm_start, int gain, int nsx, const double *Zs,
                   const double *zs, int dual)
{
    spc_qp *m = zalloc(sizeof(spc_qp));
    int k, i;
    m->N = N; m->nx = nx; m->nu = nu; m->nh = nh; m->na = na;
    m->nw = N * (nx + nu);
    m->nxs = zalloc((N + 1) * sizeof(int)); m->nus = zalloc((N + 1) * sizeof(int));
    m->nbx = zalloc((N + 1) * sizeof(int)); m->nbu = zalloc((N + 1) * sizeof(int));
    m->ng = zalloc((N + 1) * sizeof(int)); m->ns = zalloc((N + 1) * sizeof(int));
    for (k = 0; k <= N; k++) {
        m->nxs[k] = k == 0 ? 0 : nx;
        m->nus[k] = k == N ? 0 : nu;
        m->nbx[k] = m->nxs[k];
        m->nbu[k] = m->nus[k];
        m->ns[k] = k == 0 ? 0 : nsx;
    }
    m->nsx = nsx;
    m->mem[0] = zalloc(d_ocp_qp_dim_memsize(N));
    d_ocp_qp_dim_create(N, &m->dim, m->mem[0]);
#ifdef SPC_HPIPM_OLD_API  /* soft bounds counted by kind: states, inputs, general */
    d_ocp_qp_dim_set_all(m->nxs, m->nus, m->nbx, m->nbu, m->ng, m->ns, m->ng, m->ng, &m->dim);
#else
    d_ocp_qp_dim_set_all(m->nxs, m->nus, m->nbx, m->nbu, m->ng, m->ns, &m->dim);
#endif
    m->mem[1] = zalloc(d_ocp_qp_memsize(&m->dim));
    d_ocp_qp_create(&m->dim, &m->qp, m->mem[1]);
    m->mem[2] = zalloc(d_ocp_qp_sol_memsize(&m->dim));
    d_ocp_qp_sol_create(&m->dim, &m->sol, m->mem[2]);
    m->mem[3] = zalloc(d_ocp_qp_ipm_arg_memsize(&m->dim));
    d_ocp_qp_ipm_arg_create(&m->dim, &m->arg, m->mem[3]);
    d_ocp_qp_ipm_arg_set_default((enum hpipm_mode)mode, &m->arg);
    d_ocp_qp_ipm_arg_set_iter_max(&iter_max, &m->arg);
    d_ocp_qp_ipm_arg_set_mu0(&mu0, &m->arg);
    d_ocp_qp_ipm_arg_set_tol_stat(&tol_stat, &m->arg);
    d_ocp_qp_ipm_arg_set_tol_eq(&tol_eq, &m->arg);
    d_ocp_qp_ipm_arg_set_tol_ineq(&tol_ineq, &m->arg);
    d_ocp_qp_ipm_arg_set_tol_comp(&tol_comp, &m->arg);
    d_ocp_qp_ipm_arg_set_warm_start(&warm_start, &m->arg);
    /* gain: the factorisation at the solution, not at the last iterate (spc_qp_gain) */
#ifndef SPC_HPIPM_OLD_API  /* no such option there: the gain reads the factorisation left */
    d_ocp_qp_ipm_arg_set_update_fact_exit(&gain, &m->arg);
#endif
    /* dual: the multipliers of the dynamics (spc_qp_pi; speed_abs skips them) */
    if (dual) d_ocp_qp_ipm_arg_set_comp_dual_sol_eq(&dual, &m->arg);
    m->mem[4] = zalloc(d_ocp_qp_ipm_ws_memsize(&m->dim, &m->arg));
    d_ocp_qp_ipm_ws_create(&m->dim, &m->arg, &m->ws, m->mem[4]);
    /* block buffer: per stage A (nx x nx_k), B (nx x nu_k), Q, S (nu x nx), R */
    size_t nblk = 0;
    for (k = 0; k <= N; k++) {
        int xk = m->nxs[k], uk = m->nus[k];
        if (k < N) nblk += (size_t)nx * xk + (size_t)nx * uk;
        nblk += (size_t)xk * xk + (size_t)uk * xk + (size_t)uk * uk;
    }
    m->blk = zalloc(nblk * sizeof(double));
    /* vector buffer: b (nx per stage < N), then q/r, lbx/ubx, lbu/ubu, solution u/x */
    m->nvec = N * nx + 5 * m->nw;
    m->vec = zalloc(m->nvec * sizeof(double));
#define PTRS(name) m->name = zalloc((N + 1) * sizeof(double *))
    PTRS(A); PTRS(B); PTRS(b); PTRS(Q); PTRS(S); PTRS(R); PTRS(q); PTRS(r);
    PTRS(lbx); PTRS(ubx); PTRS(lbu); PTRS(ubu); PTRS(u); PTRS(x);
    m->idxbx = zalloc((N + 1) * sizeof(int *));
    m->idxbu = zalloc((N + 1) * sizeof(int *));
    m->idx = zalloc((nx > nu ? nx : nu) * sizeof(int));
    for (i = 0; i < (nx > nu ? nx : nu); i++) m->idx[i] = i;
    double *p = m->blk;
    for (k = 0; k <= N; k++) {
        int xk = m->nxs[k], uk = m->nus[k];
        if (k < N) { m->A[k] = p; p += nx * xk; m->B[k] = p; p += nx * uk; }
        m->Q[k] = p; p += xk * xk;
        m->S[k] = p; p += uk * xk;
        m->R[k] = p; p += uk * uk;
        m->idxbx[k] = m->idx; m->idxbu[k] = m->idx;
    }
    /* vec: [b | g in w order | lb in w order | ub in w order | sol in w order] */
    for (k = 0; k < N; k++) m->b[k] = m->vec + k * nx;
    double *g = m->vec + N * nx, *lb = g + m->nw, *ub = lb + m->nw, *so = ub + m->nw;
    for (k = 0; k <= N; k++) {
        /* offsets of u_k and x_k in w */
        int ou = k == 0 ? 0 : nu + (k - 1) * (nx + nu) + nx;
        int ox = nu + (k - 1) * (nx + nu);
        m->r[k] = g + ou; m->lbu[k] = lb + ou; m->ubu[k] = ub + ou; m->u[k] = so + ou;
        m->q[k] = k == 0 ? g : g + ox;
        m->lbx[k] = k == 0 ? lb : lb + ox;
        m->ubx[k] = k == 0 ? ub : ub + ox;
        m->x[k] = k == 0 ? so : so + ox;
    }
    m->h_dst = zalloc(nh * sizeof(int)); memcpy(m->h_dst, h_dst, nh * sizeof(int));
    m->a_dst = zalloc(na * sizeof(int)); memcpy(m->a_dst, a_dst, na * sizeof(int));
    m->a_mul = zalloc(na * sizeof(double)); memcpy(m->a_mul, a_mul, na * sizeof(double));
    m->b_mul = zalloc(N * nx * sizeof(double)); memcpy(m->b_mul, b_mul, N * nx * sizeof(double));
    /* soft bounds: slack i of stage k >= 1 softens box constraint nbu[k] + i (state i) */
    m->idxs = zalloc((N + 1) * sizeof(int *)); m->idxs_rev = zalloc((N + 1) * sizeof(int *));
    m->Zl = zalloc((N + 1) * sizeof(double *)); m->zl = zalloc((N + 1) * sizeof(double *));
    m->ls = zalloc((N + 1) * sizeof(double *));
    m->sidx = zalloc((N + 1) * (nsx + 1) * sizeof(int));
    m->srev = zalloc((N + 1) * (nx + nu) * sizeof(int));
    m->szz = zalloc(3 * (nsx + 1) * sizeof(double));
    for (i = 0; i < nsx; i++) {
        m->szz[i] = Zs[i]; m->szz[nsx + i] = zs[i]; m->szz[2 * nsx + i] = 0.0;
    }
    for (k = 0; k <= N; k++) {
        int *ix = m->sidx + k * (nsx + 1), *rv = m->srev + k * (nx + nu);
        for (i = 0; i < nx + nu; i++) rv[i] = -1;
        for (i = 0; i < m->ns[k]; i++) { ix[i] = m->nbu[k] + i; rv[m->nbu[k] + i] = i; }
        m->idxs[k] = ix; m->idxs_rev[k] = rv;
        m->Zl[k] = m->szz; m->zl[k] = m->szz + nsx; m->ls[k] = m->szz + 2 * nsx;
    }
    m->lr = zalloc(nu * nu * sizeof(double));
    m->p1 = zalloc(nx * nx * sizeof(double));
    m->bp = zalloc(nu * nx * sizeof(double));
    return m;
}

void spc_qp_free(spc_qp *m)
{
    int i;
    if (!m) return;
    for (i = 0; i < 5; i++) free(m->mem[i]);
    free(m->blk); free(m->vec);
    free(m->A); free(m->B); free(m->b); free(m->Q); free(m->S); free(m->R); free(m->q);
    free(m->r); free(m->lbx); free(m->ubx); free(m->lbu); free(m->ubu); free(m->u); free(m->x);
    free(m->idxbx); free(m->idxbu); free(m->idx);
    free(m->nxs); free(m->nus); free(m->nbx); free(m->nbu); free(m->ng); free(m->ns);
    free(m->h_dst); free(m->a_dst); free(m->a_mul); free(m->b_mul);
    free(m->lr); free(m->p1); free(m->bp);
    free(m->idxs); free(m->idxs_rev); free(m->Zl); free(m->zl); free(m->ls);
    free(m->sidx); free(m->srev); free(m->szz);
    free(m);
}

/* The QP's vectors (dense, in w order) into the stage-wise buffers, and every block
   (the blocks' buffer as the last solve left it) into HPIPM's QP. */
static void set_qp(spc_qp *m, const double *g, const double *ba, const double *lbx,
                   const double *ubx)
{
    int i, nw = m->nw, nb = m->N * m->nx;
    for (i = 0; i < nb; i++) m->vec[i] = -ba[i] * m->b_mul[i];
    memcpy(m->vec + nb, g, nw * sizeof(double));
    memcpy(m->vec + nb + nw, lbx, nw * sizeof(double));
    memcpy(m->vec + nb + 2 * nw, ubx, nw * sizeof(double));
    d_ocp_qp_set_all(m->A, m->B, m->b, m->Q, m->S, m->R, m->q, m->r, m->idxbx, m->lbx,
                     m->ubx, m->idxbu, m->lbu, m->ubu, NULL, NULL, NULL, NULL, m->Zl, m->Zl,
#ifdef SPC_HPIPM_OLD_API  /* no reverse slack index */
                     m->zl, m->zl, m->idxs, m->ls, m->ls, &m->qp);
#else
                     m->zl, m->zl, m->idxs, m->idxs_rev, m->ls, m->ls, &m->qp);
#endif
}

/* HPIPM's solution into dz (nw, w order). */
static void get_step(spc_qp *m, double *dz)
{
    int i, N = m->N, nw = m->nw, nb = N * m->nx;
    for (i = 0; i <= N; i++) {
        if (m->nus[i]) d_ocp_qp_sol_get_u(i, &m->sol, m->u[i]);
        if (m->nxs[i]) d_ocp_qp_sol_get_x(i, &m->sol, m->x[i]);
    }
    memcpy(dz, m->vec + nb + 3 * nw, nw * sizeof(double));
}

/* Solve min 1/2 z'Hz + g'z s.t. A z = ba, lbx <= z <= ubx (CasADi's conic data), the
   first nsx states' bounds softened (lbx - s_l <= z <= ubx + s_u, s >= 0, cost
   1/2 Z s^2 + z s on each side).
   out: dz (nw); info: [status, iterations]; res: [stat, eq, ineq, comp] residuals. */
int spc_qp_solve(spc_qp *m, const double *hnz, const double *g, const double *anz,
                 const double *ba, const double *lbx, const double *ubx, double *dz,
                 int *info, double *res)
{
    int i;
    for (i = 0; i < m->nh; i++) m->blk[m->h_dst[i]] = hnz[i];
    for (i = 0; i < m->na; i++) if (m->a_dst[i] >= 0) m->blk[m->a_dst[i]] = anz[i] * m->a_mul[i];
    set_qp(m, g, ba, lbx, ubx);
    d_ocp_qp_ipm_solve(&m->qp, &m->sol, &m->arg, &m->ws);
    int status, iter;
    d_ocp_qp_ipm_get_status(&m->ws, &status);
    d_ocp_qp_ipm_get_iter(&m->ws, &iter);
    d_ocp_qp_ipm_get_max_res_stat(&m->ws, res);
    d_ocp_qp_ipm_get_max_res_eq(&m->ws, res + 1);
    d_ocp_qp_ipm_get_max_res_ineq(&m->ws, res + 2);
    d_ocp_qp_ipm_get_max_res_comp(&m->ws, res + 3);
    get_step(m, dz);
    info[0] = status;
    info[1] = iter;
    return status;
}

/* After a solve (with the factorisation kept at the solution, gain = 1): the solution
   of the QP with new vectors g, ba and bounds (H and A unchanged) predicted by one
   Newton step of HPIPM's interior point from that solution, with its factorisation (the
   barrier of the bounds as it was at the solution): the tangential predictor.
   out: dz (nw). */
void spc_qp_predict(spc_qp *m, const double *g, const double *ba, const double *lbx,
                    const double *ubx, double *dz)
{
    set_qp(m, g, ba, lbx, ubx);
    d_ocp_qp_ipm_predict(&m->qp, &m->sol, &m->arg, &m->ws);
    get_step(m, dz);
}

/* After a solve: the multipliers of the dynamics x_k+1 = A x_k + B u_k + b, stage after
   stage (N nx), in HPIPM's scaling of the rows (divided by the next state's scale). */
void spc_qp_pi(spc_qp *m, double *pi)
{
    int k;
    for (k = 0; k < m->N; k++) d_ocp_qp_sol_get_pi(k, &m->sol, pi + k * m->nx);
}

/* After a solve: the sensitivity of the first input to the first stage's gap,
   G = d u_0 / d b_0 = -(Lr_0 Lr_0')^-1 B_0' P_1 (nu x nx, column major), from HPIPM's
   Riccati factorisation at the solution (x_0 is eliminated: x_1 = B_0 u_0 + b_0, so
   u_0 minimises 1/2 u' R~ u + ... + V_1(B_0 u_0 + b_0) with R~ = Lr_0 Lr_0' holding
   B_0' P_1 B_0 and the barrier of the bounds on u_0). */
void spc_qp_gain(spc_qp *m, double *G)
{
    int nx = m->nx, nu = m->nu, i, j, c;
    double *L = m->lr, *P = m->p1, *M = m->bp, *B = m->B[0];
    d_ocp_qp_ipm_get_ric_Lr(&m->qp, &m->arg, &m->ws, 0, L);
    d_ocp_qp_ipm_get_ric_P(&m->qp, &m->arg, &m->ws, 1, P);
    for (j = 0; j < nx; j++)
        for (c = 0; c < nu; c++) {
            double s = 0.0;
            for (i = 0; i < nx; i++) s += B[c * nx + i] * P[j * nx + i];
            M[j * nu + c] = s;
        }
    for (j = 0; j < nx; j++) {
        double *y = M + j * nu;
        for (c = 0; c < nu; c++) {  /* L y = m (lower triangle of L only) */
            double s = y[c];
            for (i = 0; i < c; i++) s -= L[i * nu + c] * y[i];
            y[c] = s / L[c * nu + c];
        }
        for (c = nu - 1; c >= 0; c--) {  /* L' z = y */
            double s = y[c];
            for (i = c + 1; i < nu; i++) s -= L[c * nu + i] * y[i];
            y[c] = s / L[c * nu + c];
        }
        for (c = 0; c < nu; c++) G[j * nu + c] = -y[c];
    }
}

"""
