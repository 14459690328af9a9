/*
 * qprate._native._kernel: the compiled implementation of the per-step rate QP specified in
 * qprate/qp/spec.py (docs/qp.md). Shared declarations of the kernel's translation units:
 *
 *   buffers.c views of input arrays, caller-owned output buffers
 *   linalg.c  small dense linear algebra (6 x 6 Cholesky and LU, Jacobi SVD, PD check)
 *   task.c    reading a block's task (Eq. 1), the joint-rate box, conditioning and assembly,
 *             the reference-mode rates, the coupled cell's closed-chain rows, verification
 *   kernel.c  the RateKernel type (life cycle, step) and the module
 *
 * and the rest of the control cycle's per-step math (docs/architecture.md, "The compiled control
 * cycle"), each beside the Python that specifies it:
 *
 *   safety.c   the safety layer's steady state (singularity proof, speed cap, the step's record)
 *   cell_fma.c the beam cell's F/T readings, Eq. 5, load balancing, FMA and its split, the sum
 *   cell_log.c, plant_io.c  the loop's log row; the plant's encoders, command and servo law
 *   motion.c   the shared MRF path, the joystick's shaping, divergence and twist mismatch
 *   arm_step.c an arm's per-update quantities (after Pinocchio's kinematics) and a two-arm commit
 */
#ifndef QPRATE_KERNEL_H
#define QPRATE_KERNEL_H

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#ifndef QPRATE_KERNEL_MAIN
#define NO_IMPORT_ARRAY
#endif
#define PY_ARRAY_UNIQUE_SYMBOL qprate_kernel_ARRAY_API
#include <numpy/arrayobject.h>

#include "api.h"
#include "constants.h"
#include "types.h"
#include "utils.h"

/* ------------------------------------------------------------------ return codes */
#define K_OK 0           /* verified answer used */
#define K_REJECTED 1     /* solver answer rejected (see fail_kind); nothing written */
#define K_NOT_PD 2       /* a block's Hessian is not positive definite (info[:, I_STATUS]); nothing written */
#define K_ERR_SHAPE (-1) /* an argument has the wrong size, type, byte order or alignment (bad_arg, bad_block) */
#define K_ERR_NONFINITE (-2)
#define K_ERR_DT (-3)
#define K_ERR_EMPTY_BOX (-4)
#define K_SVD_FAILED 3  /* the Jacobi SVD did not converge (fail_value: its info); nothing written */

/* fail_kind of K_REJECTED */
#define F_NONE 0
#define F_NONFINITE 1
#define F_BOX 2
#define F_KKT 3
#define F_STATUS 4
#define F_EQUALITY 5

/* modes */
#define MODE_QP 0
#define MODE_REFERENCE 1

/* argument indices reported in bad_arg */
enum { A_J = 0, A_R, A_RW, A_T, A_XDOT, A_Z, A_Q, A_DT, A_QDOT_PREV, A_Q_OUT, A_COUPLED, A_P, N_ARGS };

/* columns of the caller-owned (n_blocks, N_INFO) info array */
enum { I_SIGMA = 0, I_DAMPING, I_TASK_ERROR, I_KEPT, I_DEFERRED, I_STATUS, I_PATH, I_SCALING, N_INFO };

/* I_PATH values (qprate.resolvers.Path) */
#define P_QP 0
#define P_LU 1
#define P_PINV 2
#define P_SVD 3
#define P_ZERO 4

#define MAX_BLOCKS 64

/* Method tables of the control cycle's translation units (see the list above), added to the
 * module at import (cell_fma.c's table holds cell_log.c's and plant_io.c's functions too). */
extern PyMethodDef qprate_safety_methods[];
extern PyMethodDef qprate_cell_methods[];
extern PyMethodDef qprate_motion_methods[];
extern PyMethodDef qprate_arm_methods[];

/* A block's Hessian whose smallest squared Cholesky pivot is below PD_REL times its largest
 * diagonal entry (a condition number above about 1e9, e.g. a null-space weight near zero) is
 * left to the general path: DAQP's answer to it could pass the KKT check and still be off by
 * eps times the condition number. */
#define PD_REL 1e-9

typedef void (*dgesvj_t)(char *, char *, char *, int *, int *, double *, int *, double *, int *, double *, int *,
                         double *, int *, int *);
extern dgesvj_t qprate_dgesvj;
typedef void (*dgesvd_t)(char *, char *, int *, int *, double *, int *, double *, double *, int *, double *, int *,
                         double *, int *, int *);
extern dgesvd_t qprate_dgesvd;

typedef struct {
    PyObject_HEAD
    int n;                       /* total number of joints */
    int nb;                      /* number of blocks (arms) */
    int mode;                    /* MODE_QP or MODE_REFERENCE */
    int off[MAX_BLOCKS + 1];     /* first joint of each block */
    int poff[MAX_BLOCKS + 1];    /* offset of each block's (n_b, n_b) scratch */
    int width[MAX_BLOCKS];       /* number of columns of each block's Jacobian argument */
    int *cols;                   /* (n,): column of joint off[b] + j in block b's Jacobian argument */
    int has_acc;                 /* acceleration limits given */
    int uniform_w;
    double w[6];
    double mu, rho, thr, verify_tol;
    double *q_min, *q_max, *v_max, *a_max;
    /* scratch; block b's (6, n_b) pieces start at 6 off[b], its (n_b, n_b) pieces at poff[b] */
    double *jt;    /* task Jacobians, row-major (6, n_b); caller-owned when given at init */
    double *jcol;  /* the same, column-major (6, n_b) */
    double *jw;    /* World-axes wrist Jacobians, row-major (6, n_b) (closed-chain rows) */
    double *y;     /* L^-1 J (J J^T = L L^T) on the Cholesky path */
    double *vt;    /* right singular vectors (k_b, n_b), column-major, ldvt = k_b */
    double *proj;  /* V_k^T V_k */
    double *hchol; /* positive-definiteness check */
    double *work;
    int lwork;
    double *qs, *qdp, *zs, *x, *lam, *grad;
    double target[6 * MAX_BLOCKS];
    double rworld[3 * MAX_BLOCKS]; /* wrist -> MRF origin in World axes, per block */
    double lfac[36 * MAX_BLOCKS];  /* Cholesky factor of J J^T (column-major), per block */
    double linv[6 * MAX_BLOCKS];   /* reciprocals of its diagonal */
    double umat[36 * MAX_BLOCKS];  /* left singular vectors (6, k) column-major, SVD path */
    double sval[6 * MAX_BLOCKS];   /* singular values, SVD path */
    unsigned char *rec, *drop;
    int *sense;
    /* caller-owned buffers (kept for the kernel's lifetime) */
    Py_buffer qdot_buf, lb_buf, ub_buf, h_buf, g_buf, flags_buf, info_buf, jt_buf, committed_buf;
    int bufs_held, jt_held, committed_held;
    double *committed; /* caller-owned: the rates of an integrated step (q_out given), or NULL */
    unsigned long long deferred_bits; /* bit b: block b's sigma_min was proven above the threshold, not computed */
    double *qdot, *lb, *ub, *H, *g, *info;
    unsigned char *flags; /* (4, n): active_lower, active_upper, recovering, dropped */
    /* DAQP */
    DAQPWorkspace *daqp[MAX_BLOCKS]; /* one DAQP workspace per block (the box QP is block-diagonal) */
    DAQPProblem qp[MAX_BLOCKS];
    double *hblk;                    /* each block's Hessian, contiguous, for DAQP */
    /* the coupled cell: one workspace over all blocks with the closed-chain equalities */
    int neq;                         /* 6 (nb - 1) */
    DAQPWorkspace *daqp_all;
    DAQPProblem qp_all;
    double *aeq, *bu_all, *bl_all, *lam_all;
    int *sense_all;
    /* diagnostics of the last call */
    double fail_value, fail_limit;
    int iterations, solver_flag, fail_kind, fail_block, bad_arg, bad_block, max_iter;
} RateKernel;

/* A read-only view of a native float64 numpy array of exactly `rows` x `cols` (cols = 0: 1-D). */
typedef struct {
    const char *base;
    Py_ssize_t s0, s1;
} In2;

int get_in(PyObject *obj, Py_ssize_t rows, Py_ssize_t cols, In2 *out);
int get_out(PyObject *obj, Py_ssize_t size, Py_ssize_t itemsize, const char *fmt, Py_buffer *view, const char *name);
int copy_vector(PyObject *obj, int n, double **dst, const char *name);
static inline double at1(const In2 *a, Py_ssize_t i) { return *(const double *)(a->base + i * a->s0); }
static inline double at2(const In2 *a, Py_ssize_t i, Py_ssize_t j) {
    return *(const double *)(a->base + i * a->s0 + j * a->s1);
}

/* linalg.c */
int chol6(double *a, double *inv);
void chol6_forward(const double *l, const double *inv, double *b, int nrhs);
int positive_definite(const double *h, int ld, double *l, int m, double rel);
int lu6_solve(const double *a_rowmajor, const double *b, double *x);
int svd_rows(const double *jcol, int m, double *s, double *vt, double *u, double *work, int lwork);
int all_finite(const double *v, int n);

/* module-level helpers */
int bind_lapack(void);
PyObject *first_bad_twist(PyObject *mod, PyObject *o);
PyObject *finite_vector(PyObject *mod, PyObject *const *args, Py_ssize_t nargs);
PyObject *finite_matrix(PyObject *mod, PyObject *const *args, Py_ssize_t nargs);
PyObject *sigma_above(PyObject *mod, PyObject *const *args, Py_ssize_t nargs); /* linalg.c */

/* task.c */
int parse_blocks(RateKernel *self, PyObject *sizes_o, PyObject *cols_o, int *maxb_out);
int read_task(RateKernel *self, PyObject *const *args, int b, int *bad_arg);
int joint_box(RateKernel *self, const double *q, const double *qdp, int have_p, double dt);
int assemble_block(RateKernel *self, int b, int z_nonzero);
void reference_block(RateKernel *self, int b, int z_nonzero);
void closed_chain_rows(RateKernel *self);
int verify_blocks(RateKernel *self, const double *x, const double *lam_eq);
void write_outputs(RateKernel *self, const double *x);
void integrate_rates(RateKernel *self, const double *q, double dt, double *qout);

#endif
