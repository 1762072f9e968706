// Structure-exploiting primal-dual interior-point solver for optimal-control QPs (OCP-QPs).
//
//   min  sum_k 0.5 x'Q x + u'S x + 0.5 u'R u + q'x + r'u
//        + sum_soft 0.5 Zl sl^2 + zl sl + 0.5 Zu su^2 + zu su
//   s.t. x_{k+1} = A_k x_k + B_k u_k + b_k                        k = 0..N-1
//        lbx <= x_k[idxbx], lbu <= u_k[idxbu]                     (boxes)
//        lg - sl <= C_k x_k + D_k u_k <= ug + su, sl, su >= 0     (sl = su = 0 on hard rows)
//
// Mehrotra predictor-corrector (plus one Gondzio centrality corrector and iterative refinement near
// the end). The Newton step is a square-root Riccati recursion: one Cholesky factorisation of an
// (nu+nx) block per node and iteration, so the cost per iteration is linear in N. The soft slacks
// are eliminated node by node in closed form. Dense kernels are hand-written (AVX2/FMA when the CPU
// has it, chosen at run time; a portable 2-wide version otherwise).
// Conventions: only the lower triangles of Q and R are read; infinite bounds are absent constraints
// (a soft side with an infinite bound has no slack); the dynamics multipliers enter the Lagrangian
// as + pi_k' (A x_k + B u_k + b_k - x_{k+1}); the inequality multipliers are >= 0, lam_l* for the
// lower sides and lam_u* for the upper sides; stationarity reads, e.g. for x_k,
//   Q x + S'u + q - J'(lam_lbx - lam_ubx) - C'(lam_lg - lam_ug) + A_k' pi_k - pi_{k-1} = 0.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <vector>

namespace pcnmpc {

struct OcpQpDims {
  int N = 0;                // stages; nodes k = 0..N
  std::vector<int> nx, nu;  // size N+1; nu[N] == 0; nx[0] may be 0 (x0 eliminated by the caller)
  // Per node: # boxed state components, # boxed input components, # general rows, # soft general
  // rows (a subset of the ng rows, see idxs).
  std::vector<int> nbx, nbu, ng, ns;

  // Throws std::invalid_argument naming the first inconsistent field.
  void validate() const;
  bool operator==(const OcpQpDims& o) const;
  bool operator!=(const OcpQpDims& o) const { return !(*this == o); }
};

// Problem data. The constructor allocates everything: zeros, bounds +-inf, idx* = 0, 1, 2, ...
struct OcpQp {
  explicit OcpQp(const OcpQpDims& dims);
  OcpQpDims dims;
  std::vector<Eigen::MatrixXd> A, B;  // size N: nx[k+1] x nx[k], nx[k+1] x nu[k]
  std::vector<Eigen::VectorXd> b;
  std::vector<Eigen::MatrixXd> Q, S, R;  // size N+1; S is nu x nx
  std::vector<Eigen::VectorXd> q, r;
  std::vector<Eigen::VectorXi> idxbx, idxbu;        // which components are boxed
  std::vector<Eigen::VectorXd> lbx, ubx, lbu, ubu;  // +-infinity = no bound on that side
  std::vector<Eigen::MatrixXd> C, D;                // ng x nx, ng x nu
  std::vector<Eigen::VectorXd> lg, ug;
  std::vector<Eigen::VectorXi> idxs;  // indices (into the ng rows) of the soft rows, distinct
  std::vector<Eigen::VectorXd> Zl, Zu, zl, zu;  // size ns; Zl, Zu >= 0
};

// Primal-dual solution; allocated from dims and reused (also the warm-start guess).
struct OcpQpSolution {
  explicit OcpQpSolution(const OcpQpDims& dims);
  std::vector<Eigen::VectorXd> x, u, pi;  // pi: dynamics multipliers, size N (pi[k] has nx[k+1])
  std::vector<Eigen::VectorXd> lam_lbx, lam_ubx, lam_lbu, lam_ubu, lam_lg, lam_ug, sl, su;
  std::vector<Eigen::VectorXd> lam_ls, lam_us;  // multipliers of sl >= 0, su >= 0 (size ns)
  double objective = 0.0;
};

enum class QpStatus { Solved, MaxIterations, Infeasible, NumericalError, InvalidInput };
const char* to_string(QpStatus s);

struct QpSettings {
  int max_iter = 50;
  double tol_stat = 1e-8, tol_eq = 1e-8, tol_ineq = 1e-8, tol_comp = 1e-8;  // absolute, inf-norms
  double reg = 1e-10;            // added to the diagonal of every stage Hessian
  bool warm_start = false;       // use sol.x/u/sl/su/pi/lam_* as the initial guess
  double mu0 = 1.0;              // cold start: slacks >= sqrt(mu) and multipliers = mu / slack with
  double mu0_min = 1e-2;         // mu = clamp(primal violation of z = 0, mu0_min, mu0)
  bool mehrotra_start = false;   // cold start: then one affine step and Mehrotra's shift
  bool warm_duals = true;        // warm start: also take the multipliers from sol
  double warm_floor = 1e-2;      // ... and floor slacks and multipliers at this value
  double warm_adapt = 1e-2;      // > 0: floor = clamp(warm_adapt * residual of the guess,
  double warm_floor_min = 1e-6;  //        warm_floor_min, warm_floor)
  double warm_mu = 1e-2;         // warm start without duals: mu0 of the centred slacks/multipliers
  double warm_restart_alpha = 1e-2;  // two warm-started steps shorter than this: restart cold
  double tau = 0.995;                // fraction-to-the-boundary factor (tends to 1 as mu -> 0)
  double infeas_tol = 1e-7;          // Farkas certificate tolerance (see OcpQpSolver)
  double infeas_dual = 1e6;          // the certificate is tested once max |multiplier| exceeds this
  int gondzio_max = 1;  // Gondzio centrality correctors per iteration (each one back-solve)
  int itref_max = 2;    // iterative-refinement passes per iteration (when mu < itref_mu)
  double itref_mu = 1e-4;
  bool check_input = true;  // scan the data for NaN/inf (cheap)
  // Between two termination tests that cannot pass, take the linear residuals as (1 - alpha) times
  // the last ones instead of recomputing them (exact for the Newton step up to rounding; the
  // tests themselves, and every iteration with refinement, use the true residuals).
  bool estimate_residuals = true;
  // Try a step that the estimate above and the exact complementarity after it say meets every
  // tolerance: the predictor's (then no corrector), and in an iteration that would refine (mu <
  // itref_mu) the unrefined one (then no refinement check). Kept if the true residuals at the new
  // iterate pass (the solve ends there), else undone to the bit. Needs estimate_residuals.
  bool trial_step = true;
  // Skip the zero blocks of the stage matrices in the factorisation: found exactly (every entry
  // compared with 0) when the QP is set up, per 4-row block of [B'; A'] and of [D C]', so that a
  // dense stage takes the dense path. E.g. the vehicles' thrust states are driven by their own
  // inputs only, and the perception rows touch neither inputs nor thrusts. false: always dense.
  bool exploit_structure = true;
};

struct QpStats {
  QpStatus status = QpStatus::InvalidInput;
  int iterations = 0;
  double res_stat = 0.0, res_eq = 0.0, res_ineq = 0.0, res_comp = 0.0;  // inf-norms at exit
  double solve_time_us = 0.0;
  double mu = 0.0;      // average complementarity at exit
  double alpha = 0.0;   // last step length
  int refinements = 0;  // iterative-refinement passes in total
  int correctors = 0;   // accepted Gondzio correctors in total
  int restarts = 0;     // cold restarts of a warm start (see warm_restart_alpha)
  int structured_nodes = 0;  // nodes factorised along their zero blocks (exploit_structure)
  int trials = 0;            // steps tried before correction or refinement (trial_step), of which
  int trials_kept = 0;       // ... kept (the others undone and refined)
  int affine_steps = 0;      // kept trials that were the predictor's step (no corrector)
};

// Termination (checked at every iterate, residuals as inf-norms):
// - Solved: stationarity, dynamics, inequality residual and the largest complementarity product
//   lam_i t_i all below their (absolute) tolerances.
// - Infeasible: a normalised Farkas certificate of the hard constraints is found in the dual
//   iterate y = (lam, pi). With |y| = max |y_i| >= infeas_dual, the constraint forces satisfy
//   |G'y|_inf <= infeas_tol |y| and the certificate's gap sum_i c_i y_i <= -infeas_tol |y|, so no
//   primal point satisfies the constraints (the multipliers of an infeasible problem diverge along
//   such a direction). Also immediately when a finite hard lower bound exceeds its upper bound.
// - NumericalError: a Cholesky factorisation fails twice (the second time with a larger shift), a
//   step is non-finite (the last finite iterate is returned) or stalls (alpha < 1e-12 without a
//   certificate).
// - MaxIterations: max_iter iterations without the above.
// - InvalidInput: sizes differing from dims, NaN/inf in the data other than infinite bounds, a
//   lower bound +inf or an upper bound -inf, Zl/Zu < 0, indices out of range or a soft row listed
//   twice. The solution is left untouched.
// The solution never contains NaN.
// Warm start: z, pi and the soft slacks (and with warm_duals the multipliers) come from sol, the
// slacks t and multipliers are floored (warm_floor, adapted to how well the guess solves this
// problem); two steps shorter than warm_restart_alpha restart the solve cold (stats.restarts).
// Cold start: z = 0 (in an RTI scheme in delta coordinates this is the shifted plan), with mu
// following the primal violation of z = 0 between mu0_min and mu0.
class OcpQpSolver {
 public:
  explicit OcpQpSolver(const OcpQpDims& dims, const QpSettings& settings = {});
  ~OcpQpSolver();
  OcpQpSolver(OcpQpSolver&&) noexcept;
  OcpQpSolver& operator=(OcpQpSolver&&) noexcept;
  OcpQpSolver(const OcpQpSolver&) = delete;
  OcpQpSolver& operator=(const OcpQpSolver&) = delete;

  // No heap allocation. qp.dims must equal dims(). warm_start: sol is the initial guess.
  QpStatus solve(const OcpQp& qp, OcpQpSolution& sol);
  const QpStats& stats() const { return stats_; }
  QpSettings& settings() { return settings_; }
  const QpSettings& settings() const { return settings_; }
  const OcpQpDims& dims() const { return dims_; }

 private:
  struct Workspace;
  OcpQpDims dims_;
  QpSettings settings_;
  QpStats stats_;
  std::unique_ptr<Workspace> ws_;
};

// The dense kernels in use: "avx2-fma" when the CPU has AVX2 and FMA, else "generic". Passing
// true forces the generic ones (testing both paths on one machine); not thread-safe.
const char* ocp_qp_kernels(bool force_generic = false);

}  // namespace pcnmpc
