// The whole FastMPC control step in one compiled call (see solvers/mpc/native.py).
//
// Python condenses the tracking QP (49) of each PWA piece once (solvers/mpc/fast.py) and hands
// the matrices over with fastmpc_set_piece (through ctypes); the QP solvers are set up once per
// piece: DAQP's dual active-set workspaces (warm-started from the last step's working set) or
// PIQP's dense interior-point solvers.  On DAQP a QP that DAQP reports failed is solved again by
// PIQP (counted in the info).  The Python-callable `step` of the extension module _fastmpc then does what
// FastMPC.control does on the "piqp" backend without leaving C++: bias update, piece location
// (rectangular grids), the step's QP vectors, the QP without state bounds, the exact screening
// of its predicted states, the full QP when needed, and the clipped input.  Every matrix is
// passed row-major (C order), as NumPy stores it.

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

#include <piqp/piqp.hpp>

extern "C" {
#include <api.h>
#include <auxiliary.h>
#include <utils.h>
}

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <memory>
#include <vector>

namespace {

using Mat = Eigen::MatrixXd;
using Vec = Eigen::VectorXd;
using RowMajorMap = Eigen::Map<const Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>;
using VecMap = Eigen::Map<const Vec>;
using Solver = piqp::DenseSolver<double>;
using CRef = piqp::CVecRef<double>;

Mat from_rows(const double* data, int rows, int cols) { return RowMajorMap(data, rows, cols); }

// One QP  min 1/2 w'Hw + f'w  s.t.  lower <= [w; G w] <= upper  on DAQP's workspace API: H and
// G are factored once (setup on the first solve), then each solve updates f and the bounds and
// starts from the last working set.
class DaqpQP {
  public:
    DaqpQP(const Mat& H, const Mat& G, double primal_tolerance, int max_iter)
        : n_(int(H.rows())), rows_(int(G.rows())), tolerance_(primal_tolerance), max_iter_(max_iter),
          H_(std::size_t(n_) * n_), A_(std::size_t(rows_) * n_), f_(n_), upper_(n_ + rows_), lower_(n_ + rows_),
          x_(n_), lam_(n_ + rows_), sense_(n_ + rows_, 0) {
        for (int i = 0; i < n_; ++i)
            for (int j = 0; j < n_; ++j) H_[i * n_ + j] = H(i, j);
        for (int i = 0; i < rows_; ++i)
            for (int j = 0; j < n_; ++j) A_[i * n_ + j] = G(i, j);
    }
    DaqpQP(const DaqpQP&) = delete;
    DaqpQP& operator=(const DaqpQP&) = delete;
    ~DaqpQP() { release(); }

    // Solve with linear term f and bounds [w_lo, w_hi] on w, [g_lo, g_hi] on G w (infinite
    // entries allowed).  Returns DAQP's exit flag (> 0 solved; setup and update errors < 0).
    int solve(const double* f, const double* w_lo, const double* w_hi, const double* g_lo, const double* g_hi) {
        std::copy(f, f + n_, f_.begin());
        for (int i = 0; i < n_ + rows_; ++i) {
            lower_[i] = clip(i < n_ ? w_lo[i] : g_lo[i - n_]);
            upper_[i] = clip(i < n_ ? w_hi[i] : g_hi[i - n_]);
        }
        int flag = work_ == nullptr ? setup() : daqp_update_ldp(DAQP_UPDATE_v | DAQP_UPDATE_d, work_, &problem_);
        if (flag < 0) return flag;
        DAQPResult result{x_.data(), lam_.data(), 0, 0, 0, 0, 0, 0, 0};
        daqp_solve(&result, work_);
        iterations = result.iter;
        solve_time = result.solve_time;
        if (result.exitflag <= 0) daqp_deactivate_constraints(work_);  // the next solve starts cold
        return result.exitflag;
    }
    const double* x() const { return x_.data(); }
    // Forget the workspace: the next solve sets DAQP up again, exactly as a new controller's first does.
    void release() {
        if (work_ == nullptr) return;
        free_daqp_ldp(work_);
        free_daqp_workspace(work_);
        std::free(work_);
        work_ = nullptr;
    }
    int iterations = 0;
    double solve_time = 0.0;

  private:
    static double clip(double value) { return std::min(std::max(value, -DAQP_INF), DAQP_INF); }

    int setup() {
        problem_ = DAQPProblem{};
        problem_.n = n_;
        problem_.m = n_ + rows_;
        problem_.ms = n_;
        problem_.H = H_.data();
        problem_.f = f_.data();
        problem_.A = A_.data();
        problem_.bupper = upper_.data();
        problem_.blower = lower_.data();
        problem_.sense = sense_.data();
        work_ = static_cast<DAQPWorkspace*>(std::calloc(1, sizeof(DAQPWorkspace)));
        allocate_daqp_settings(work_);
        DAQPSettings* settings = work_->settings;
        settings->primal_tol = tolerance_;
        settings->iter_limit = max_iter_;
        const int flag = setup_daqp(&problem_, work_, nullptr);
        if (flag < 0) {  // setup_daqp freed the rest of the workspace
            std::free(settings);
            std::free(work_);
            work_ = nullptr;
        }
        return flag;
    }

    int n_, rows_;
    double tolerance_;
    int max_iter_;
    std::vector<double> H_, A_, f_, upper_, lower_, x_, lam_;
    std::vector<int> sense_;
    DAQPProblem problem_{};
    DAQPWorkspace* work_ = nullptr;
};

struct Piece {
    Mat KF;         // (n_w, 2 nx + nu): linear term from v = [x, u_prev, C + d_hat]
    Mat K;          // (n_w, N nx): linear term from the reference
    Mat F_bounded;  // (n_x_rows, 2 nx + nu): free response at the bounded steps
    Mat S_bounded;  // (n_x_rows, n_w): effect of w at the bounded steps
    Mat AB;         // (nx, nx + nu) and C (nx): the piece's dynamics, for the bias estimate
    Vec C;
    Solver full;     // PIQP: the QP with the state bounds, and the screened QP without them
    Solver relaxed;
    std::unique_ptr<DaqpQP> daqp_full, daqp_relaxed;  // DAQP's (qp_solver DAQP only)
};

// What PIQP reported over the QPs of one step (the screened QP, and the full one when needed).
struct SolveStats {
    double solve_time = 0.0, update_time = 0.0;
    int iterations = 0, qps = 0, qp_fallbacks = 0;

    void add(const piqp::Result<double>& result) {
        solve_time += result.info.solve_time;
        update_time += result.info.update_time;
        iterations += int(result.info.iter);
        ++qps;
    }
};

enum QPSolver { PIQP = 0, DAQP = 1 };

// A plant stepped inside `cycle` (fastmpc_link_plant): an FMI 2.0 Co-Simulation instance's
// fmi2SetReal, fmi2DoStep and fmi2GetReal, its component, the value references of the inputs u
// and states x, and the plant's own buffers of u and x (FmuPlant's, so that it reads what was done).
using SetReal = int (*)(void*, const unsigned*, size_t, const double*);
using GetReal = int (*)(void*, const unsigned*, size_t, double*);
using DoStep = int (*)(void*, double, double, int);

struct PlantLink {
    SetReal set_real = nullptr;
    DoStep do_step = nullptr;
    GetReal get_real = nullptr;
    void* component = nullptr;
    const unsigned* u_vr = nullptr;
    const unsigned* x_vr = nullptr;
    double* u = nullptr;
    double* x = nullptr;
    double time_scale = 1.0;  // FMU time units per hour
    double h = 0.0;           // the sample step, hours
    int status = 0;           // the FMI status of the call that failed
};

// What `cycle` returns (FmuPlant.LINK_FAILURES names the failures)
enum CycleCode { CYCLE_DONE = 0, CYCLE_PIECE_MISSING = 1, CYCLE_INPUT_NOT_FINITE = 2, CYCLE_SET_REAL = 3,
                 CYCLE_DO_STEP = 4, CYCLE_GET_REAL = 5, CYCLE_STATE_NOT_FINITE = 6 };

struct Controller {
    int nx, nu, N, Nc, n_w, n_moves, n_x_rows;
    bool screen;
    int qp_solver, daqp_max_iter;
    double tolerance, bias_gain, x_scale_max, daqp_tolerance;
    Vec u_lo, u_hi, u_scale, du_max, step, x_min, x_max;
    bool move_bounded;
    // rectangular location: per partitioned dimension its input index, stride and inner breakpoints
    std::vector<int> locate_dims, locate_strides;
    std::vector<std::vector<double>> inner;
    Vec domain_lo, domain_hi;
    std::vector<std::unique_ptr<Piece>> pieces;
    // state
    Vec bias, z_last, w_last;  // w_last: the last step's QP solution w (0 after a fallback)
    int piece_last = -1;
    // per-step buffers
    Vec v, reference, c, h_l, h_u, x_l, x_u, bounded, predicted, error, z;
    // inputs read by `step`, and the caller's output buffers (fastmpc_set_outputs)
    Vec x_in, u_prev_in, reference_in;
    double* u_out = nullptr;
    double* info_out = nullptr;
    const double* bias_source = nullptr;  // an estimator's d_hat, read at every step (fastmpc_follow_bias)
    const double* state_source = nullptr;  // an estimator's x_hat, controlled from in a plant cycle
    PlantLink plant;

    void configure(Solver& solver, int max_iter) const {
        auto& s = solver.settings();
        s.verbose = false;
        s.compute_timings = true;
        s.max_iter = max_iter;
        s.preconditioner_reuse_on_update = true;
        s.eps_abs = s.eps_rel = tolerance;
        s.eps_duality_gap_abs = s.eps_duality_gap_rel = tolerance;
    }

    int locate(const Vec& point, bool& outside) const {
        int index = 0;
        for (size_t j = 0; j < locate_dims.size(); ++j) {
            const auto& b = inner[j];
            const double value = point[locate_dims[j]];
            index += int(std::upper_bound(b.begin(), b.end(), value) - b.begin()) * locate_strides[j];
        }
        outside = false;
        for (int d = 0; d < domain_lo.size(); ++d)
            if (point[d] < domain_lo[d] || point[d] > domain_hi[d]) outside = true;
        return index;
    }

    void variable_bounds(const double* u_prev) {
        for (int j = 0; j < Nc; ++j)
            for (int i = 0; i < nu; ++i) {
                const double offset = u_prev[i] / u_scale[i];
                x_l[j * nu + i] = u_lo[i] / u_scale[i] - offset;
                x_u[j * nu + i] = u_hi[i] / u_scale[i] - offset;
            }
        if (move_bounded)
            for (int i = 0; i < nu; ++i) {
                x_l[i] = std::max(x_l[i], -step[i]);
                x_u[i] = std::min(x_u[i], step[i]);
            }
    }
};

// info layout shared with native.py
enum Info { PIECE, STATUS, SOLVE_TIME, ITERATIONS, SLACK, OUTSIDE, FALLBACK, FULL_QP, QPS, UPDATE_TIME, STEP_TIME,
            SOLVER, QP_FALLBACKS, INFO_SIZE };

}  // namespace

extern "C" {

int fastmpc_info_size() { return INFO_SIZE; }

// sizes: nx, nu, N, Nc, n_moves, n_x_rows, n_pieces, screen (0/1), qp_solver (QPSolver), DAQP's iteration limit
// reals: tolerance (PIQP's eps), bias_gain, x_scale_max, DAQP's primal tolerance
void* fastmpc_create(const int* sizes, const double* reals, const double* u_lo, const double* u_hi,
                     const double* du_max, const double* x_min, const double* x_max) {
    auto* m = new Controller();
    m->nx = sizes[0]; m->nu = sizes[1]; m->N = sizes[2]; m->Nc = sizes[3];
    m->n_moves = sizes[4]; m->n_x_rows = sizes[5];
    m->pieces.resize(sizes[6]);
    m->screen = sizes[7] != 0;
    m->qp_solver = sizes[8];
    m->daqp_max_iter = sizes[9];
    m->n_w = m->Nc * m->nu;
    m->tolerance = reals[0]; m->bias_gain = reals[1]; m->x_scale_max = reals[2]; m->daqp_tolerance = reals[3];
    const int nx = m->nx, nu = m->nu;
    m->u_lo = VecMap(u_lo, nu); m->u_hi = VecMap(u_hi, nu);
    m->u_scale = m->u_hi - m->u_lo;
    m->du_max = VecMap(du_max, nu);
    m->move_bounded = m->du_max.allFinite();
    m->step = m->du_max.cwiseMin(m->u_scale).cwiseQuotient(m->u_scale);
    m->x_min = VecMap(x_min, m->n_x_rows); m->x_max = VecMap(x_max, m->n_x_rows);
    m->bias = Vec::Zero(nx);
    m->z_last = Vec::Zero(nx + nu);
    m->w_last = Vec::Zero(m->n_w);
    m->z = Vec::Zero(nx + nu);
    m->v = Vec::Zero(2 * nx + nu);
    m->reference = Vec::Zero(m->N * nx);
    m->x_in = Vec::Zero(nx);
    m->u_prev_in = Vec::Zero(nu);
    m->reference_in = Vec::Zero(m->N * nx);
    m->c = Vec::Constant(m->n_w + nx, 0.0);
    m->bounded = Vec::Zero(m->n_x_rows);
    m->predicted = Vec::Zero(m->n_x_rows);
    m->error = Vec::Zero(nx);
    const double inf = std::numeric_limits<double>::infinity();
    const int rows = m->n_moves + 2 * m->n_x_rows;
    m->h_l = Vec::Zero(rows); m->h_u = Vec::Zero(rows);
    for (int r = 0; r < m->n_moves; ++r) {
        m->h_l[r] = -m->step[r % nu];
        m->h_u[r] = m->step[r % nu];
    }
    m->h_l.segment(m->n_moves, m->n_x_rows).setConstant(-inf);
    m->h_u.segment(m->n_moves + m->n_x_rows, m->n_x_rows).setConstant(inf);
    m->x_l = Vec::Zero(m->n_w + nx);
    m->x_u = Vec::Zero(m->n_w + nx);
    m->x_u.tail(nx).setConstant(inf);  // the slacks have no upper bound
    return m;
}

// The slack penalty rho is the tail of the linear term (constant).
void fastmpc_set_slack_penalty(void* handle, double penalty) {
    auto* m = static_cast<Controller*>(handle);
    m->c.tail(m->nx).setConstant(penalty);
}

// n_dims partitioned input dimensions: dims, strides, inner-breakpoint counts, the concatenated
// inner breakpoints; then the domain box over all nx + nu inputs.
void fastmpc_set_locator(void* handle, int n_dims, const int* dims, const int* strides, const int* counts,
                         const double* inner, const double* lo, const double* hi) {
    auto* m = static_cast<Controller*>(handle);
    m->locate_dims.assign(dims, dims + n_dims);
    m->locate_strides.assign(strides, strides + n_dims);
    m->inner.clear();
    for (int j = 0; j < n_dims; ++j) {
        m->inner.emplace_back(inner, inner + counts[j]);
        inner += counts[j];
    }
    m->domain_lo = VecMap(lo, m->nx + m->nu);
    m->domain_hi = VecMap(hi, m->nx + m->nu);
}

int fastmpc_set_piece(void* handle, int index, int max_iter, const double* KF, const double* K,
                      const double* F_bounded, const double* S_bounded, const double* P, const double* G,
                      const double* P_relaxed, const double* G_relaxed, const double* AB, const double* C) {
    auto* m = static_cast<Controller*>(handle);
    if (index < 0 || index >= int(m->pieces.size())) return -1;
    const int nx = m->nx, nu = m->nu, n_w = m->n_w, n_v = 2 * nx + nu;
    auto piece = std::make_unique<Piece>();
    piece->KF = from_rows(KF, n_w, n_v);
    piece->K = from_rows(K, n_w, m->N * nx);
    piece->F_bounded = from_rows(F_bounded, m->n_x_rows, n_v);
    piece->S_bounded = from_rows(S_bounded, m->n_x_rows, n_w);
    piece->AB = from_rows(AB, nx, nx + nu);
    piece->C = VecMap(C, nx);
    const Mat P_full = from_rows(P, n_w + nx, n_w + nx);
    const Mat G_full = from_rows(G, m->n_moves + 2 * m->n_x_rows, n_w + nx);
    m->configure(piece->full, max_iter);
    piece->full.setup(P_full, m->c, piqp::nullopt, piqp::nullopt, G_full, m->h_l, m->h_u, m->x_l, m->x_u);
    const Mat P_w = from_rows(P_relaxed, n_w, n_w);
    const Mat G_w = from_rows(G_relaxed, m->n_moves, n_w);
    if (m->qp_solver == DAQP) {
        piece->daqp_full = std::make_unique<DaqpQP>(P_full, G_full, m->daqp_tolerance, m->daqp_max_iter);
        piece->daqp_relaxed = std::make_unique<DaqpQP>(P_w, G_w, m->daqp_tolerance, m->daqp_max_iter);
    }
    m->configure(piece->relaxed, max_iter);
    const Vec c_w = m->c.head(n_w), x_l = m->x_l.head(n_w), x_u = m->x_u.head(n_w);
    if (m->n_moves > 0) {
        const Vec h_l = m->h_l.head(m->n_moves), h_u = m->h_u.head(m->n_moves);
        piece->relaxed.setup(P_w, c_w, piqp::nullopt, piqp::nullopt, G_w, h_l, h_u, x_l, x_u);
    } else {
        piece->relaxed.setup(P_w, c_w, piqp::nullopt, piqp::nullopt, piqp::nullopt, piqp::nullopt,
                             piqp::nullopt, x_l, x_u);
    }
    m->pieces[index] = std::move(piece);
    return 0;
}

// Where `step` writes the input (nu values) and the info vector (INFO_SIZE values).
void fastmpc_set_outputs(void* handle, double* u_out, double* info) {
    auto* m = static_cast<Controller*>(handle);
    m->u_out = u_out;
    m->info_out = info;
}

// pointers: fmi2SetReal, fmi2DoStep, fmi2GetReal, the component, the value references of u and x,
// the plant's u and x buffers (see PlantLink).
void fastmpc_link_plant(void* handle, void* const* pointers, double time_scale, double h) {
    auto& link = static_cast<Controller*>(handle)->plant;
    link.set_real = reinterpret_cast<SetReal>(pointers[0]);
    link.do_step = reinterpret_cast<DoStep>(pointers[1]);
    link.get_real = reinterpret_cast<GetReal>(pointers[2]);
    link.component = pointers[3];
    link.u_vr = static_cast<const unsigned*>(pointers[4]);
    link.x_vr = static_cast<const unsigned*>(pointers[5]);
    link.u = static_cast<double*>(pointers[6]);
    link.x = static_cast<double*>(pointers[7]);
    link.time_scale = time_scale;
    link.h = h;
    link.status = 0;
}

int fastmpc_plant_status(void* handle) { return static_cast<Controller*>(handle)->plant.status; }

void fastmpc_reset(void* handle) {
    auto* m = static_cast<Controller*>(handle);
    m->bias.setZero();
    m->piece_last = -1;
    for (auto& piece : m->pieces)
        if (piece && piece->daqp_full) {
            piece->daqp_full->release();
            piece->daqp_relaxed->release();
        }
}

void fastmpc_bias(void* handle, double* out) {
    auto* m = static_cast<Controller*>(handle);
    Eigen::Map<Vec>(out, m->nx) = m->bias;
}

// An outside estimate of d_hat (a state estimator's disturbance): kept while bias_gain is 0.
void fastmpc_set_bias(void* handle, const double* bias) {
    auto* m = static_cast<Controller*>(handle);
    m->bias = VecMap(bias, m->nx);
}

// d_hat read from `source` (nx values the caller keeps up to date) at the start of every step; null: not.
void fastmpc_follow_bias(void* handle, const double* source) {
    static_cast<Controller*>(handle)->bias_source = source;
}

// A plant cycle controls from `source` (nx values: an estimate the caller keeps up to date) instead of the
// plant's state; null: from the plant's state.
void fastmpc_follow_state(void* handle, const double* source) {
    static_cast<Controller*>(handle)->state_source = source;
}

// The last step's prediction data: v = [x, u_prev, C + d_hat] (2 nx + nu values) and the QP's w
// (n_w values); returns its piece (-1 before the first step).
int fastmpc_last_plan(void* handle, double* v_out, double* w_out) {
    auto* m = static_cast<Controller*>(handle);
    Eigen::Map<Vec>(v_out, m->v.size()) = m->v;
    Eigen::Map<Vec>(w_out, m->n_w) = m->w_last;
    return m->piece_last;
}

}  // extern "C"

namespace {

// What solving one QP gave: whether it is solved, the solver's status, which solver, its solution.
struct QPOutcome {
    bool solved = false;
    int status = 0;
    int solver = PIQP;
    const double* x = nullptr;
};

QPOutcome piqp_outcome(Solver& solver, SolveStats& stats) {
    const piqp::Status status = solver.solve();
    stats.add(solver.result());
    return {status == piqp::Status::PIQP_SOLVED, int(status), PIQP, solver.result().x.data()};
}

// The QP on DAQP when it is the chosen solver (`daqp` set), else, or when DAQP reports failure,
// on PIQP (`piqp_solve`).  The step's vectors m->c, m->x_l, m->x_u, m->h_l and m->h_u start with
// the entries of either QP (the screened QP's are the heads of the full QP's).
template <class PiqpSolve>
QPOutcome solve_qp(DaqpQP* daqp, Controller* m, SolveStats& stats, PiqpSolve piqp_solve) {
    if (daqp != nullptr) {
        const int flag = daqp->solve(m->c.data(), m->x_l.data(), m->x_u.data(), m->h_l.data(), m->h_u.data());
        stats.solve_time += daqp->solve_time;
        stats.iterations += daqp->iterations;
        ++stats.qps;
        if (flag == DAQP_EXIT_OPTIMAL || flag == DAQP_EXIT_SOFT_OPTIMAL) return {true, flag, DAQP, daqp->x()};
        ++stats.qp_fallbacks;
    }
    return piqp_solve();
}

// One control step on the inputs in m->x_in, m->u_prev_in and the first ref_rows rows of
// m->reference_in (1 row: constant; fewer than N: the last row is held).  piece_in < 0: locate
// (x, u_prev) on the rectangular grid here.  Returns 0 with the input and the info written,
// or 1 when the piece info[PIECE] has not been handed over yet (nothing else changed).
int control_step(Controller* m, int ref_rows, int piece_in) {
    const double* x = m->x_in.data();
    const double* u_prev = m->u_prev_in.data();
    const double* reference = m->reference_in.data();
    double* u_out = m->u_out;
    double* info = m->info_out;
    const auto started = std::chrono::steady_clock::now();
    const int nx = m->nx, nu = m->nu, n_w = m->n_w;
    for (int i = 0; i < nx; ++i) m->z[i] = x[i];
    for (int i = 0; i < nu; ++i) m->z[nx + i] = u_prev[i];
    bool outside = false;
    int index = piece_in;
    if (index < 0) index = m->locate(m->z, outside);  // else the caller located it (and knows `outside`)
    info[PIECE] = index;
    if (index >= int(m->pieces.size()) || !m->pieces[index]) return 1;
    Piece& p = *m->pieces[index];

    if (m->bias_source) m->bias = VecMap(m->bias_source, nx);
    if (m->piece_last >= 0 && m->bias_gain != 0.0) {  // d_hat: the last prediction error, filtered
        const Piece& last = *m->pieces[m->piece_last];
        m->error.noalias() = last.AB * m->z_last;
        m->error = m->z.head(nx) - m->error - last.C;
        m->bias = (1 - m->bias_gain) * m->bias + m->bias_gain * m->error;
    }
    m->v.head(nx) = m->z.head(nx);
    m->v.segment(nx, nu) = m->z.tail(nu);
    m->v.tail(nx) = p.C + m->bias;
    for (int k = 0; k < m->N; ++k) {
        const int row = std::min(k, ref_rows - 1);
        for (int i = 0; i < nx; ++i) m->reference[k * nx + i] = reference[row * nx + i];
    }
    m->c.head(n_w).noalias() = p.KF * m->v;
    m->c.head(n_w).noalias() -= p.K * m->reference;
    m->bounded.noalias() = p.F_bounded * m->v;
    m->h_u.segment(m->n_moves, m->n_x_rows) = m->x_max - m->bounded;
    m->h_l.segment(m->n_moves + m->n_x_rows, m->n_x_rows) = m->x_min - m->bounded;
    m->variable_bounds(u_prev);

    SolveStats stats;
    double slack = 0.0;
    QPOutcome outcome;
    bool accepted = false;
    if (m->screen) {
        outcome = solve_qp(p.daqp_relaxed.get(), m, stats, [&] {
            p.relaxed.update(piqp::nullopt, CRef(m->c.head(n_w)), piqp::nullopt, piqp::nullopt, piqp::nullopt,
                             piqp::nullopt, piqp::nullopt, CRef(m->x_l.head(n_w)), CRef(m->x_u.head(n_w)));
            return piqp_outcome(p.relaxed, stats);
        });
        if (outcome.solved) {
            m->predicted.noalias() = p.S_bounded * VecMap(outcome.x, n_w);
            m->predicted += m->bounded;
            const double excess =
                std::max((m->predicted - m->x_max).maxCoeff(), (m->x_min - m->predicted).maxCoeff());
            accepted = excess <= m->tolerance * 10 * m->x_scale_max;
        }
    }
    if (!accepted) {
        outcome = solve_qp(p.daqp_full.get(), m, stats, [&] {
            p.full.update(piqp::nullopt, CRef(m->c), piqp::nullopt, piqp::nullopt, piqp::nullopt, CRef(m->h_l),
                          CRef(m->h_u), CRef(m->x_l), CRef(m->x_u));
            return piqp_outcome(p.full, stats);
        });
        slack = VecMap(outcome.x + n_w, nx).maxCoeff();
    }
    const double* solution = outcome.x;
    bool solved = outcome.solved;
    for (int i = 0; solved && i < n_w + (accepted ? 0 : nx); ++i)
        if (!std::isfinite(solution[i])) solved = false;
    for (int i = 0; i < nu; ++i) {
        double u = u_prev[i];
        if (solved) {
            double move = solution[i] * m->u_scale[i];
            if (m->move_bounded) move = std::min(std::max(move, -m->du_max[i]), m->du_max[i]);
            u += move;
        }
        u_out[i] = std::min(std::max(u, m->u_lo[i]), m->u_hi[i]);
        m->z[nx + i] = u_out[i];
    }
    if (solved) m->w_last = VecMap(solution, n_w);
    else m->w_last.setZero();
    m->z_last = m->z;
    m->piece_last = index;
    info[STATUS] = outcome.status;
    info[SOLVER] = outcome.solver;
    info[QP_FALLBACKS] = stats.qp_fallbacks;
    info[SOLVE_TIME] = stats.solve_time;
    info[ITERATIONS] = stats.iterations;
    info[SLACK] = solved ? slack : 0.0;
    info[OUTSIDE] = outside ? 1.0 : 0.0;
    info[FALLBACK] = solved ? 0.0 : 1.0;
    info[FULL_QP] = accepted ? 0.0 : 1.0;
    info[QPS] = stats.qps;
    info[UPDATE_TIME] = stats.update_time;
    info[STEP_TIME] = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    return 0;
}

// Reads a float64 array of shape (n,), or (rows, n) when max_rows > 0, into out (at most max_rows
// rows, row-major).  Returns the rows read, or -1 with a Python exception set.  A C-contiguous
// float64 NumPy array is read directly (a tenth of the buffer protocol's cost); anything else
// through the buffer protocol.
Py_ssize_t read_rows(PyObject* object, Py_ssize_t n, Py_ssize_t max_rows, double* out, const char* name) {
    if (PyArray_Check(object)) {
        auto* array = reinterpret_cast<PyArrayObject*>(object);
        const int ndim = PyArray_NDIM(array);
        const npy_intp* shape = PyArray_DIMS(array);
        if (PyArray_TYPE(array) == NPY_DOUBLE && PyArray_IS_C_CONTIGUOUS(array) &&
            ((ndim == 1 && shape[0] == n) || (ndim == 2 && shape[0] >= 1 && shape[1] == n && max_rows > 0))) {
            const Py_ssize_t rows = ndim == 1 ? 1 : std::min(Py_ssize_t(shape[0]), max_rows);
            std::copy_n(static_cast<const double*>(PyArray_DATA(array)), rows * n, out);
            return rows;
        }
    }
    Py_buffer view;
    if (PyObject_GetBuffer(object, &view, PyBUF_RECORDS_RO) != 0) return -1;
    const char* format = view.format ? view.format : "B";
    if (*format == '<' || *format == '=' || *format == '@') ++format;
    const bool is_double = format[0] == 'd' && format[1] == 0 && view.itemsize == sizeof(double);
    const bool shape_ok = (view.ndim == 1 && view.shape[0] == n) ||
                          (view.ndim == 2 && view.shape[0] >= 1 && view.shape[1] == n && max_rows > 0);
    if (!is_double || !shape_ok) {
        PyBuffer_Release(&view);
        PyErr_Format(PyExc_ValueError, "%s: expected float64 values of shape (%zd,)%s", name, n,
                     max_rows > 0 ? " or (rows, n)" : "");
        return -1;
    }
    const Py_ssize_t rows = view.ndim == 1 ? 1 : std::min(view.shape[0], max_rows);
    const Py_ssize_t row_stride = view.ndim == 1 ? 0 : view.strides[0];
    const Py_ssize_t column_stride = view.strides[view.ndim - 1];
    const char* base = static_cast<const char*>(view.buf);
    for (Py_ssize_t r = 0; r < rows; ++r)
        for (Py_ssize_t i = 0; i < n; ++i)
            out[r * n + i] = *reinterpret_cast<const double*>(base + r * row_stride + i * column_stride);
    PyBuffer_Release(&view);
    return rows;
}

// step(handle, x, u_prev, x_ref, piece) -> 0 (input and info written) or 1 (piece missing)
PyObject* py_step(PyObject*, PyObject* const* args, Py_ssize_t nargs) {
    if (nargs != 5) {
        PyErr_SetString(PyExc_TypeError, "step(handle, x, u_prev, x_ref, piece) takes 5 arguments");
        return nullptr;
    }
    auto* m = static_cast<Controller*>(PyLong_AsVoidPtr(args[0]));
    const long piece = PyLong_AsLong(args[4]);
    if (!m || PyErr_Occurred()) return nullptr;
    if (!m->u_out || !m->info_out) {
        PyErr_SetString(PyExc_RuntimeError, "step: output buffers not set (fastmpc_set_outputs)");
        return nullptr;
    }
    if (read_rows(args[1], m->nx, 0, m->x_in.data(), "x") < 0) return nullptr;
    if (read_rows(args[2], m->nu, 0, m->u_prev_in.data(), "u_prev") < 0) return nullptr;
    const Py_ssize_t rows = read_rows(args[3], m->nx, m->N, m->reference_in.data(), "x_ref");
    if (rows < 0) return nullptr;
    // The GIL is kept: releasing and taking it again would cost a fifth of a step.
    return PyLong_FromLong(control_step(m, int(rows), int(piece)));
}

// One sample step of the linked plant under this controller, from t (hours): the control step on
// the plant's x and last input, that input checked finite and written, fmi2DoStep over h, the
// states read back and checked finite.  Returns a CycleCode; on CYCLE_PIECE_MISSING nothing was
// done, on a failure the FMI status is kept (fastmpc_plant_status).
int plant_cycle(Controller* m, int ref_rows, double t) {
    PlantLink& link = m->plant;
    const double* x = m->state_source ? m->state_source : link.x;
    for (int i = 0; i < m->nx; ++i) m->x_in[i] = x[i];
    for (int i = 0; i < m->nu; ++i) m->u_prev_in[i] = link.u[i];
    if (control_step(m, ref_rows, -1) != 0) return CYCLE_PIECE_MISSING;
    for (int i = 0; i < m->nu; ++i) {
        if (!std::isfinite(m->u_out[i])) return CYCLE_INPUT_NOT_FINITE;
        link.u[i] = m->u_out[i];
    }
    link.status = link.set_real(link.component, link.u_vr, size_t(m->nu), link.u);
    if (link.status > 1) return CYCLE_SET_REAL;
    link.status = link.do_step(link.component, t * link.time_scale, link.h * link.time_scale, 1);
    if (link.status > 1) return CYCLE_DO_STEP;
    link.status = link.get_real(link.component, link.x_vr, size_t(m->nx), link.x);
    if (link.status > 1) return CYCLE_GET_REAL;
    for (int i = 0; i < m->nx; ++i)
        if (!std::isfinite(link.x[i])) return CYCLE_STATE_NOT_FINITE;
    return CYCLE_DONE;
}

// cycle(handle, x_ref, t) -> CycleCode
PyObject* py_cycle(PyObject*, PyObject* const* args, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "cycle(handle, x_ref, t) takes 3 arguments");
        return nullptr;
    }
    auto* m = static_cast<Controller*>(PyLong_AsVoidPtr(args[0]));
    const double t = PyFloat_AsDouble(args[2]);
    if (!m || PyErr_Occurred()) return nullptr;
    if (!m->u_out || !m->info_out || !m->plant.do_step) {
        PyErr_SetString(PyExc_RuntimeError, "cycle: output buffers or plant not set");
        return nullptr;
    }
    const Py_ssize_t rows = read_rows(args[1], m->nx, m->N, m->reference_in.data(), "x_ref");
    if (rows < 0) return nullptr;
    return PyLong_FromLong(plant_cycle(m, int(rows), t));
}

PyMethodDef methods[] = {
    {"step", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)(void)>(py_step)), METH_FASTCALL,
     "step(handle, x, u_prev, x_ref, piece) -> 0, or 1 when the located piece is missing"},
    {"cycle", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)(void)>(py_cycle)), METH_FASTCALL,
     "cycle(handle, x_ref, t) -> 0, 1 when the located piece is missing, else the plant's failure code"},
    {nullptr, nullptr, 0, nullptr}};

PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fastmpc", "The compiled FastMPC step.", -1, methods};

}  // namespace

extern "C" {

void fastmpc_destroy(void* handle) { delete static_cast<Controller*>(handle); }

}  // extern "C"

PyMODINIT_FUNC PyInit__fastmpc(void) {
    import_array();  // NumPy's C API (returns NULL with the error set when it cannot be loaded)
    return PyModule_Create(&module);
}
