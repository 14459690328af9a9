/*
 * One step's problem, block by block (see kernel.h and docs/qp.md): the task in the requested
 * axes with Eq. 1, the joint-rate box, conditioning, the Hessian and linear term of the
 * specification in qprate/qp/spec.py, the reference mode's rates (Eq. 2 / Eq. 7), the coupled
 * cell's closed-chain rows, the verification of an answer and the outputs (rates, and the
 * integrated angles of a fused step or a commit).
 */
#include "kernel.h"

#include <float.h>
#include <math.h>
#include <string.h>


static PyObject *item(PyObject *tup, int b, int nb) {
    if (!PyTuple_Check(tup) || PyTuple_GET_SIZE(tup) != nb) return NULL;
    return PyTuple_GET_ITEM(tup, b);
}

/* Block b's task: J in the task axes (jt, jcol), the World-axes wrist Jacobian (jw), the wrist
 * -> MRF offset in World (rworld) and the Eq. 1 wrist twist (target). The Jacobian argument is
 * the wrist's in World axes at the wrist origin (Pinocchio's LOCAL_WORLD_ALIGNED), or, when the
 * wrist origins p are given (A_P), the joints' spatial Jacobian in World (Pinocchio's data.J),
 * shifted here to the wrist: v_wrist = v_0 - p x w. */
int read_task(RateKernel *self, PyObject *const *args, int b, int *bad_arg) {
    const int nb = self->nb, m = self->off[b + 1] - self->off[b];
    In2 aj, ar, arw, at, ax, ap;
    PyObject *oj = item(args[A_J], b, nb), *orr = item(args[A_R], b, nb), *orw = item(args[A_RW], b, nb),
             *ot = item(args[A_T], b, nb), *ox = item(args[A_XDOT], b, nb);
    const int have_p = args[A_P] != Py_None;
    double p0[3] = {0.0, 0.0, 0.0};
    if (have_p) {
        PyObject *op = item(args[A_P], b, nb);
        if (op == NULL || get_in(op, 3, 0, &ap)) { *bad_arg = A_P; return K_ERR_SHAPE; }
        for (int i = 0; i < 3; i++) {
            p0[i] = at1(&ap, i);
            if (!isfinite(p0[i])) { *bad_arg = A_P; return K_ERR_NONFINITE; }
        }
    }
    if (oj == NULL || get_in(oj, 6, self->width[b], &aj)) { *bad_arg = A_J; return K_ERR_SHAPE; }
    const int *cols = self->cols + self->off[b];
    if (orr == NULL || (orr != Py_None && get_in(orr, 3, 3, &ar))) { *bad_arg = A_R; return K_ERR_SHAPE; }
    if (ot == NULL || (ot != Py_None && get_in(ot, 3, 0, &at))) { *bad_arg = A_T; return K_ERR_SHAPE; }
    if (orw == NULL || (ot != Py_None && get_in(orw, 3, 3, &arw))) { *bad_arg = A_RW; return K_ERR_SHAPE; }
    if (ox == NULL && get_in(args[A_XDOT], nb, 6, &ax) == 0) { /* one (nb, 6) array: its row b */
        ax.base += b * ax.s0;
        ax.s0 = ax.s1;
    } else if (ox == NULL || get_in(ox, 6, 0, &ax)) {
        *bad_arg = A_XDOT;
        return K_ERR_SHAPE;
    }
    const int have_r = orr != Py_None, have_t = ot != Py_None;
    double *target = self->target + 6 * b;
    for (int i = 0; i < 6; i++) {
        target[i] = at1(&ax, i);
        if (!isfinite(target[i])) { *bad_arg = A_XDOT; return K_ERR_NONFINITE; }
    }
    double R[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    if (have_r)
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) {
                R[3 * i + j] = at2(&ar, i, j);
                if (!isfinite(R[3 * i + j])) { *bad_arg = A_R; return K_ERR_NONFINITE; }
            }
    double *jt = self->jt + 6 * self->off[b], *jcol = self->jcol + 6 * self->off[b];
    double *jw = self->jw + 6 * self->off[b];
    for (int j = 0; j < m; j++) {
        double c[6];
        for (int i = 0; i < 6; i++) {
            c[i] = at2(&aj, i, cols[j]);
            if (!isfinite(c[i])) { *bad_arg = A_J; return K_ERR_NONFINITE; }
        }
        if (have_p) { /* spatial (World origin) -> the wrist origin: v -= p x w */
            const double v0 = p0[1] * c[5] - p0[2] * c[4], v1 = p0[2] * c[3] - p0[0] * c[5],
                         v2 = p0[0] * c[4] - p0[1] * c[3];
            c[0] -= v0;
            c[1] -= v1;
            c[2] -= v2;
        }
        for (int i = 0; i < 6; i++) jw[i * m + j] = c[i];
        if (have_r) {
            for (int i = 0; i < 3; i++) {
                jt[i * m + j] = R[3 * i] * c[0] + R[3 * i + 1] * c[1] + R[3 * i + 2] * c[2];
                jt[(3 + i) * m + j] = R[3 * i] * c[3] + R[3 * i + 1] * c[4] + R[3 * i + 2] * c[5];
            }
        } else {
            for (int i = 0; i < 6; i++) jt[i * m + j] = c[i];
        }
        for (int i = 0; i < 6; i++) jcol[i + 6 * j] = jt[i * m + j];
    }
    double *r = self->rworld + 3 * b;
    r[0] = r[1] = r[2] = 0.0;
    if (have_t) {
        /* Eq. 1: r = World_R_Wrist t (wrist -> MRF origin in World), p = R r in the task axes */
        double t[3], p[3];
        for (int i = 0; i < 3; i++) {
            t[i] = at1(&at, i);
            if (!isfinite(t[i])) { *bad_arg = A_T; return K_ERR_NONFINITE; }
        }
        for (int i = 0; i < 3; i++) {
            r[i] = at2(&arw, i, 0) * t[0] + at2(&arw, i, 1) * t[1] + at2(&arw, i, 2) * t[2];
            if (!isfinite(r[i])) { *bad_arg = A_RW; return K_ERR_NONFINITE; }
        }
        for (int i = 0; i < 3; i++) p[i] = have_r ? R[3 * i] * r[0] + R[3 * i + 1] * r[1] + R[3 * i + 2] * r[2] : r[i];
        const double *wv = target + 3;
        target[0] += p[1] * wv[2] - p[2] * wv[1];
        target[1] += p[2] * wv[0] - p[0] * wv[2];
        target[2] += p[0] * wv[1] - p[1] * wv[0];
        for (int i = 0; i < 3; i++)
            if (!isfinite(target[i])) { *bad_arg = A_XDOT; return K_ERR_NONFINITE; }
    }
    return K_OK;
}

/* The joint-rate box of qprate.limits.JointBounds (QP mode), or [-v_max, v_max] (reference
 * mode, which has no position limits). Infinite position limits give velocity bounds only.
 * Returns K_OK or K_ERR_EMPTY_BOX. */
int joint_box(RateKernel *self, const double *q, const double *qdp, int have_p, double dt) {
    double *lb = self->lb, *ub = self->ub;
    for (int i = 0; i < self->n; i++) {
        const double v = self->v_max[i];
        self->drop[i] = 0;
        if (self->mode == MODE_REFERENCE) {
            lb[i] = -v;
            ub[i] = v;
            self->rec[i] = 0;
            continue;
        }
        double lo = (self->q_min[i] - q[i]) / dt, hi = (self->q_max[i] - q[i]) / dt;
        lo = lo > -v ? lo : -v;
        hi = hi < v ? hi : v;
        const int below = lo > v, above = hi < -v;
        if (below) lo = v;
        if (above) hi = -v;
        self->rec[i] = below || above || q[i] < self->q_min[i] || q[i] > self->q_max[i];
        if (self->has_acc && have_p) {
            const double a = self->a_max[i] * dt;
            double alb = qdp[i] - a, aub = a + qdp[i];
            alb = lo > alb ? lo : alb;
            aub = hi < aub ? hi : aub;
            const int drop = alb > aub || self->rec[i];
            self->drop[i] = (unsigned char)drop;
            if (!drop) { lo = alb; hi = aub; }
        }
        lb[i] = lo;
        ub[i] = hi;
        if (!(lo <= hi)) return K_ERR_EMPTY_BOX;
    }
    return K_OK;
}

/* Block b's conditioning, projector P = V_k^T V_k, Hessian block and linear term:
 *   H_bb = J^T W J + (lambda^2 - mu) P + (mu + rho) I,  g_b = -J^T W X - mu (z - P z).
 * Returns K_OK, K_NOT_PD (QP mode: the block's Hessian is not positive definite) or K_SVD_FAILED. */
int assemble_block(RateKernel *self, int b, int z_nonzero) {
    const int n = self->n, o = self->off[b], m = self->off[b + 1] - o, k = m < 6 ? m : 6;
    const double *jt = self->jt + 6 * o, *jcol = self->jcol + 6 * o, *target = self->target + 6 * b;
    double *y = self->y + 6 * o, *vt = self->vt + 6 * o, *proj = self->proj + self->poff[b];
    double *info = self->info + N_INFO * b;
    double *lf = self->lfac + 36 * b, *li = self->linv + 6 * b;
    double damping = 0.0, sigma_min = NAN;
    int kept = k, chol_path = 0;
    /* Cholesky of J J^T - threshold^2 I proves sigma_min > threshold (no damping, full row
     * rank); then P = Y^T Y with Y = L^-1 J, J J^T = L L^T. Otherwise one SVD. */
    if (m >= 6) {
        double shift[36], inv[6];
        for (int a = 0; a < 6; a++)
            for (int c = a; c < 6; c++) {
                double acc = 0.0;
                for (int j = 0; j < m; j++) acc += jt[a * m + j] * jt[c * m + j];
                lf[a + 6 * c] = lf[c + 6 * a] = acc;
            }
        memcpy(shift, lf, sizeof(shift));
        for (int a = 0; a < 6; a++) shift[a * 7] -= self->thr * self->thr;
        if (chol6(shift, inv) == 0 && chol6(lf, li) == 0) {
            memcpy(y, jcol, sizeof(double) * 6 * m);
            chol6_forward(lf, li, y, m);
            chol_path = 1;
        }
    }
    if (chol_path) {
        for (int a = 0; a < m; a++)
            for (int c = a; c < m; c++) {
                double pr = 0.0;
                for (int r = 0; r < 6; r++) pr += y[r + 6 * a] * y[r + 6 * c];
                proj[a * m + c] = proj[c * m + a] = pr;
            }
    } else {
        double *s = self->sval + 6 * b;
        double *u = self->mode == MODE_REFERENCE ? self->umat + 36 * b : NULL;
        const int svd_info = svd_rows(jcol, m, s, vt, u, self->work, self->lwork);
        if (svd_info != 0) {
            info[I_STATUS] = 2;
            self->fail_value = svd_info;
            return K_SVD_FAILED;
        }
        const double smax = s[0];
        sigma_min = 6 <= m ? s[k - 1] : 0.0;
        const double keep_tol = (double)(m > 6 ? m : 6) * DBL_EPSILON * (smax > 1e-300 ? smax : 1e-300);
        if (s[k - 1] <= keep_tol) {
            kept = 0;
            for (int i = 0; i < k; i++)
                if (s[i] > keep_tol) kept++;
        }
        damping = sigma_min < self->thr ? self->thr * self->thr - sigma_min * sigma_min : 0.0;
        for (int a = 0; a < m; a++)
            for (int c = a; c < m; c++) {
                double pr = 0.0;
                for (int i = 0; i < kept; i++) pr += vt[i + k * a] * vt[i + k * c];
                proj[a * m + c] = proj[c * m + a] = pr;
            }
    }
    info[I_SIGMA] = sigma_min;
    info[I_DAMPING] = damping;
    info[I_KEPT] = kept;
    info[I_DEFERRED] = chol_path;
    if (chol_path) self->deferred_bits |= 1ULL << b;
    else self->deferred_bits &= ~(1ULL << b);
    info[I_STATUS] = 0;
    info[I_PATH] = P_QP;
    info[I_SCALING] = 1.0;
    const double mu = self->mu, coef = damping - mu, diag = mu + self->rho;
    double *H = self->H + (size_t)o * n + o, *g = self->g + o;
    for (int a = 0; a < m; a++) {
        double ga = 0.0;
        for (int r = 0; r < 6; r++) ga += jt[r * m + a] * (self->uniform_w ? target[r] : self->w[r] * target[r]);
        g[a] = -ga;
        for (int c = a; c < m; c++) {
            double h = 0.0;
            if (self->uniform_w)
                for (int r = 0; r < 6; r++) h += jt[r * m + a] * jt[r * m + c];
            else
                for (int r = 0; r < 6; r++) h += jt[r * m + a] * (self->w[r] * jt[r * m + c]);
            h += coef * proj[a * m + c];
            if (a == c) h += diag;
            H[(size_t)a * n + c] = H[(size_t)c * n + a] = h;
        }
    }
    if (z_nonzero) {
        const double *z = self->zs + o;
        for (int j = 0; j < m; j++) {
            double pz = 0.0;
            for (int c = 0; c < m; c++) pz += proj[j * m + c] * z[c];
            g[j] -= mu * (z[j] - pz);
        }
    }
    if (self->mode == MODE_QP && !positive_definite(H, n, self->hchol + self->poff[b], m, PD_REL)) {
        info[I_STATUS] = 1;
        return K_NOT_PD;
    }
    return K_OK;
}

/* Reference mode (docs/equations.md, Eq. 2 and Eq. 7) for block b, after assemble_block:
 * LU for a square Jacobian proven above the threshold, J^T (J J^T)^-1 X for a redundant one,
 * the damped SVD s / (s^2 + lambda^2) inside the singular neighbourhood, plus the null-space
 * term (I - P) z; then one factor <= 1 scales the block's rates within the velocity limits.
 * A non-finite result (a finite but enormous command) becomes zero rate (path ZERO). */
void reference_block(RateKernel *self, int b, int z_nonzero) {
    const int o = self->off[b], m = self->off[b + 1] - o, k = m < 6 ? m : 6;
    const double *jt = self->jt + 6 * o, *target = self->target + 6 * b, *proj = self->proj + self->poff[b];
    double *info = self->info + N_INFO * b, *x = self->x + o;
    int path;
    if (info[I_DEFERRED] != 0.0) {
        if (m == 6 && lu6_solve(jt, target, x) == 0) {
            path = P_LU;
        } else { /* x = Y^T (L^-1 X), Y = L^-1 J */
            double t[6];
            memcpy(t, target, sizeof(t));
            chol6_forward(self->lfac + 36 * b, self->linv + 6 * b, t, 1);
            const double *y = self->y + 6 * o;
            for (int j = 0; j < m; j++) {
                double acc = 0.0;
                for (int r = 0; r < 6; r++) acc += y[r + 6 * j] * t[r];
                x[j] = acc;
            }
            path = P_PINV;
        }
    } else {
        const double *s = self->sval + 6 * b, *u = self->umat + 36 * b, *vt = self->vt + 6 * o;
        const double lam2 = info[I_DAMPING];
        const int kept = (int)info[I_KEPT];
        path = lam2 > 0.0 ? P_SVD : P_PINV;
        for (int j = 0; j < m; j++) x[j] = 0.0;
        for (int i = 0; i < k; i++) {
            if (lam2 == 0.0 && i >= kept) break; /* exact pseudoinverse: rank loss is not inverted */
            double ux = 0.0;
            for (int r = 0; r < 6; r++) ux += u[r + 6 * i] * target[r];
            const double f = s[i] / (s[i] * s[i] + lam2) * ux;
            for (int j = 0; j < m; j++) x[j] += f * vt[i + k * j];
        }
    }
    if (z_nonzero) {
        const double *z = self->zs + o;
        for (int j = 0; j < m; j++) {
            double pz = 0.0;
            for (int c = 0; c < m; c++) pz += proj[j * m + c] * z[c];
            x[j] += z[j] - pz;
        }
    }
    double ratio = 0.0;
    int finite = 1;
    for (int j = 0; j < m; j++) {
        if (!isfinite(x[j])) { finite = 0; break; }
        const double rj = fabs(x[j]) / self->v_max[o + j];
        ratio = rj > ratio ? rj : ratio;
    }
    double scaling = 1.0;
    if (!finite || !isfinite(ratio)) {
        for (int j = 0; j < m; j++) x[j] = 0.0;
        path = P_ZERO;
        scaling = 0.0;
    } else if (ratio > 1.0) {
        scaling = 1.0 / ratio;
        for (int j = 0; j < m; j++) x[j] *= scaling;
    }
    info[I_PATH] = path;
    info[I_SCALING] = scaling;
}

/* The coupled cell's closed-chain rows A x = 0 (row-major, 6 (nb - 1) x n): the MRF twist seen
 * through arm i equals that through arm 0, J_MRF,i qdot_i - J_MRF,0 qdot_0 = 0, World axes, with
 * J_MRF = [[I, -[r]x], [0, I]] J_W (Eq. 1 inverted: v_M = v_W - r x w). */
void closed_chain_rows(RateKernel *self) {
    const int n = self->n;
    memset(self->aeq, 0, sizeof(double) * (size_t)self->neq * n);
    for (int b = 0; b < self->nb; b++) {
        const int o = self->off[b], m = self->off[b + 1] - o;
        const double *jw = self->jw + 6 * o, *r = self->rworld + 3 * b;
        const double sign = b == 0 ? -1.0 : 1.0;
        const int first = b == 0 ? 0 : b - 1, last = b == 0 ? self->nb - 1 : b;
        for (int blk = first; blk < last; blk++) {
            double *rows = self->aeq + (size_t)6 * blk * n;
            for (int j = 0; j < m; j++) {
                const double wx = jw[3 * m + j], wy = jw[4 * m + j], wz = jw[5 * m + j];
                const double e[6] = {jw[0 * m + j] - (r[1] * wz - r[2] * wy), jw[1 * m + j] - (r[2] * wx - r[0] * wz),
                                     jw[2 * m + j] - (r[0] * wy - r[1] * wx), wx, wy, wz};
                for (int i = 0; i < 6; i++) rows[(size_t)i * n + o + j] = sign * e[i];
            }
        }
    }
}

/* Verification of a QP answer x, as qprate.solvers.verify: finite; box violation <= verify_tol;
 * with the closed-chain rows (lam_eq not NULL), their residual <= verify_tol; KKT stationarity
 * and multiplier signs of grad = H x + g (+ A^T lam_eq) within 1e-6 max(1, |g|_inf), per block.
 * Returns K_OK or K_REJECTED (fail_kind, fail_block, fail_value, fail_limit set). */
int verify_blocks(RateKernel *self, const double *x, const double *lam_eq) {
    const int n = self->n;
    const double *lb = self->lb, *ub = self->ub, *H = self->H, *g = self->g;
    double *grad = self->grad;
    if (lam_eq != NULL) {
        double worst = 0.0;
        for (int r = 0; r < self->neq; r++) {
            double acc = 0.0;
            const double *row = self->aeq + (size_t)r * n;
            for (int j = 0; j < n; j++) acc += row[j] * x[j];
            worst = fabs(acc) > worst ? fabs(acc) : worst;
        }
        if (!(worst <= self->verify_tol)) {
            self->fail_kind = F_EQUALITY;
            self->fail_block = -1;
            self->fail_value = worst;
            self->fail_limit = self->verify_tol;
            return K_REJECTED;
        }
    }
    for (int b = 0; b < self->nb; b++) {
        const int o = self->off[b], m = self->off[b + 1] - o;
        double ineq = -INFINITY;
        for (int i = o; i < o + m; i++) {
            if (!isfinite(x[i])) { self->fail_kind = F_NONFINITE; self->fail_block = b; return K_REJECTED; }
            double e = lb[i] - x[i], f = x[i] - ub[i];
            e = e > f ? e : f;
            if (e > ineq) ineq = e;
        }
        if (ineq > self->verify_tol) {
            self->fail_kind = F_BOX;
            self->fail_block = b;
            self->fail_value = ineq > 0.0 ? ineq : 0.0;
            return K_REJECTED;
        }
        double stat = 0.0, gmax = 1.0;
        for (int i = o; i < o + m; i++) {
            double acc = g[i];
            const double *hrow = H + (size_t)i * n;
            if (lam_eq != NULL) {
                for (int j = 0; j < n; j++) acc += hrow[j] * x[j];
                for (int r = 0; r < self->neq; r++) acc += self->aeq[(size_t)r * n + i] * lam_eq[r];
            } else {
                for (int j = 0; j < m; j++) acc += hrow[o + j] * x[o + j];
            }
            grad[i] = acc;
            const double scale = 1e-7 * (fabs(x[i]) > 1.0 ? fabs(x[i]) : 1.0);
            const int at_lb = x[i] <= lb[i] + scale, at_ub = x[i] >= ub[i] - scale;
            double viol;
            if (at_lb && at_ub) viol = 0.0;
            else if (at_lb) viol = -acc > 0.0 ? -acc : 0.0;
            else if (at_ub) viol = acc > 0.0 ? acc : 0.0;
            else viol = fabs(acc);
            if (viol > stat) stat = viol;
            if (fabs(g[i]) > gmax) gmax = fabs(g[i]);
        }
        const double limit = 1e-6 * gmax;
        if (stat > limit) {
            self->fail_kind = F_KKT;
            self->fail_block = b;
            self->fail_value = stat;
            self->fail_limit = limit;
            return K_REJECTED;
        }
    }
    return K_OK;
}

/* Accepted rates x: qdot (clipped into the box), the active-bound flags, the relaxation flags
 * and each block's task residual |J qdot - X|. */
void write_outputs(RateKernel *self, const double *x) {
    const int n = self->n;
    const double *lb = self->lb, *ub = self->ub;
    double *qd = self->qdot;
    unsigned char *act_lo = self->flags, *act_hi = self->flags + n, *recov = self->flags + 2 * n,
                  *dropped = self->flags + 3 * n;
    for (int i = 0; i < n; i++) {
        double v = x[i] > lb[i] ? x[i] : lb[i];
        qd[i] = v < ub[i] ? v : ub[i];
        if (self->mode == MODE_REFERENCE) {
            const int at = fabs(qd[i]) >= self->v_max[i] * (1.0 - 1e-12);
            act_lo[i] = at && qd[i] < 0.0;
            act_hi[i] = at && qd[i] > 0.0;
        } else {
            double tol = 1e-9 * (fabs(lb[i]) > 1.0 ? fabs(lb[i]) : 1.0);
            double tol_u = 1e-9 * fabs(ub[i]);
            tol_u = tol > tol_u ? tol : tol_u;
            act_lo[i] = qd[i] <= lb[i] + tol;
            act_hi[i] = qd[i] >= ub[i] - tol_u;
        }
        recov[i] = self->rec[i];
        dropped[i] = self->drop[i];
    }
    for (int b = 0; b < self->nb; b++) {
        const int o = self->off[b], m = self->off[b + 1] - o;
        const double *jt = self->jt + 6 * o, *target = self->target + 6 * b;
        double e2 = 0.0;
        for (int r = 0; r < 6; r++) {
            double acc = 0.0;
            for (int j = 0; j < m; j++) acc += jt[r * m + j] * qd[o + j];
            acc -= target[r];
            e2 += acc * acc;
        }
        self->info[N_INFO * b + I_TASK_ERROR] = sqrt(e2);
    }
}

/* first_bad_twist(x): -1 when x (an array, or a tuple of arrays) holds only native float64 arrays
 * of shape (6,) with finite entries; else the index of the first that does not (0 for an array). */
static int twist_ok(PyObject *o) {
    In2 a;
    if (get_in(o, 6, 0, &a)) return 0;
    for (int i = 0; i < 6; i++)
        if (!isfinite(at1(&a, i))) return 0;
    return 1;
}

PyObject *first_bad_twist(PyObject *Py_UNUSED(mod), PyObject *o) {
    if (PyTuple_Check(o)) {
        for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(o); i++)
            if (!twist_ok(PyTuple_GET_ITEM(o, i))) return PyLong_FromSsize_t(i);
        return PyLong_FromLong(-1);
    }
    return PyLong_FromLong(twist_ok(o) ? -1 : 0);
}

/* finite_matrix(x, rows, cols) -> bool: x is a native, aligned float64 array of shape (rows, cols), finite. */
PyObject *finite_matrix(PyObject *Py_UNUSED(mod), PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) { PyErr_SetString(PyExc_TypeError, "finite_matrix(x, rows, cols)"); return NULL; }
    long r = PyLong_AsLong(args[1]), c = PyLong_AsLong(args[2]);
    if ((r == -1 || c == -1) && PyErr_Occurred()) return NULL;
    In2 a;
    if (r < 0 || c < 1 || get_in(args[0], r, c, &a)) Py_RETURN_FALSE;
    for (long i = 0; i < r; i++)
        for (long j = 0; j < c; j++)
            if (!isfinite(at2(&a, i, j))) Py_RETURN_FALSE;
    Py_RETURN_TRUE;
}

/* finite_vector(x, n) -> bool: x is a native, aligned float64 array of shape (n,), finite. */
PyObject *finite_vector(PyObject *Py_UNUSED(mod), PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) { PyErr_SetString(PyExc_TypeError, "finite_vector(x, n)"); return NULL; }
    long n = PyLong_AsLong(args[1]);
    if (n == -1 && PyErr_Occurred()) return NULL;
    In2 a;
    if (n < 0 || get_in(args[0], n, 0, &a)) Py_RETURN_FALSE;
    for (long i = 0; i < n; i++)
        if (!isfinite(at1(&a, i))) Py_RETURN_FALSE;
    Py_RETURN_TRUE;
}


/* Block layout of a kernel: sizes (one per arm) and, optionally, the Jacobian columns of each. */
int parse_blocks(RateKernel *self, PyObject *sizes_o, PyObject *cols_o, int *maxb_out) {
    if (!PyTuple_Check(sizes_o) || PyTuple_GET_SIZE(sizes_o) < 1 || PyTuple_GET_SIZE(sizes_o) > MAX_BLOCKS) {
        PyErr_Format(PyExc_ValueError, "sizes must be a tuple of 1 to %d block sizes", MAX_BLOCKS);
        return -1;
    }
    const int nb = (int)PyTuple_GET_SIZE(sizes_o);
    int n = 0, pn = 0, maxb = 0;
    for (int b = 0; b < nb; b++) {
        long m = PyLong_AsLong(PyTuple_GET_ITEM(sizes_o, b));
        if (m < 1 || m > 1024) {
            if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "block sizes must be in [1, 1024]; got %ld", m);
            return -1;
        }
        self->off[b] = n;
        self->poff[b] = pn;
        n += (int)m;
        pn += (int)(m * m);
        maxb = (int)m > maxb ? (int)m : maxb;
    }
    self->off[nb] = n;
    self->poff[nb] = pn;
    self->n = n;
    self->nb = nb;
    *maxb_out = maxb;
    /* columns: None (block b's Jacobian has exactly its n_b columns), or per block a tuple of
     * (width, c_0, ..., c_{n_b - 1}): the Jacobian argument has `width` columns, joint j's is c_j */
    self->cols = malloc(sizeof(int) * n);
    if (!self->cols) { PyErr_NoMemory(); return -1; }
    for (int b = 0; b < nb; b++) {
        const int m = self->off[b + 1] - self->off[b];
        self->width[b] = m;
        for (int j = 0; j < m; j++) self->cols[self->off[b] + j] = j;
    }
    if (cols_o == Py_None) return 0;
    if (!PyTuple_Check(cols_o) || PyTuple_GET_SIZE(cols_o) != nb) {
        PyErr_SetString(PyExc_ValueError, "columns must be None or one tuple per block");
        return -1;
    }
    for (int b = 0; b < nb; b++) {
        const int m = self->off[b + 1] - self->off[b];
        PyObject *t = PyTuple_GET_ITEM(cols_o, b);
        if (!PyTuple_Check(t) || PyTuple_GET_SIZE(t) != m + 1) {
            PyErr_Format(PyExc_ValueError, "columns[%d] must be a tuple (width, c_0, ..., c_%d)", b, m - 1);
            return -1;
        }
        long wdt = PyLong_AsLong(PyTuple_GET_ITEM(t, 0));
        if (wdt < m || wdt > 4096) {
            if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "columns[%d]: width %ld out of range", b, wdt);
            return -1;
        }
        self->width[b] = (int)wdt;
        for (int j = 0; j < m; j++) {
            long c = PyLong_AsLong(PyTuple_GET_ITEM(t, j + 1));
            if (c < 0 || c >= wdt) {
                if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "columns[%d]: column %ld out of range", b, c);
                return -1;
            }
            self->cols[self->off[b] + j] = (int)c;
        }
    }
    return 0;
}


/* q_out = q + qdot dt from the rates in the caller's qdot buffer (as solved, or changed by rate
 * filters); in QP mode a joint that is not recovering (flags row 2) is clamped into its limits
 * exactly (the box keeps it inside up to rounding). The rates are copied to the committed buffer. */
void integrate_rates(RateKernel *self, const double *q, double dt, double *qout) {
    const int n = self->n;
    const double *qd = self->qdot;
    const unsigned char *recov = self->flags + 2 * n;
    for (int i = 0; i < n; i++) {
        double v = q[i] + qd[i] * dt;
        if (self->mode == MODE_QP && !recov[i]) {
            v = v > self->q_min[i] ? v : self->q_min[i];
            v = v < self->q_max[i] ? v : self->q_max[i];
        }
        qout[i] = v;
    }
    if (self->committed != NULL) memcpy(self->committed, qd, sizeof(double) * n);
}
