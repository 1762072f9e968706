// Bindings of the OCP-QP solver. The per-node lists of OcpQp and OcpQpSolution are exposed as
// Python lists of numpy arrays that VIEW the C++ storage (writable in place: qp.A[3][:] = M); the
// list setters and set_<field>(k, value) copy with a shape check.
#include <pybind11/eigen.h>
#include <pybind11/numpy.h>
#include <pybind11/stl.h>

#include <cmath>
#include <initializer_list>
#include <limits>
#include <optional>
#include <sstream>
#include <string>

#include "bindings.hpp"
#include "pcnmpc/ocp_qp.hpp"
#include "pcnmpc/ocp_qp_kernels.hpp"

namespace py = pybind11;

namespace pcnmpc::bindings {

namespace {

using Eigen::MatrixXd;
using Eigen::VectorXd;
using Eigen::VectorXi;

py::array view(MatrixXd& m, py::handle base) {
  const auto s = static_cast<py::ssize_t>(sizeof(double));
  return py::array_t<double>(
      {static_cast<py::ssize_t>(m.rows()), static_cast<py::ssize_t>(m.cols())},
      {s, s * static_cast<py::ssize_t>(m.rows())}, m.data(), base);
}
template <class Vec>
py::array view(Vec& v, py::handle base) {
  using Scalar = typename Vec::Scalar;
  return py::array_t<Scalar>({static_cast<py::ssize_t>(v.size())},
                             {static_cast<py::ssize_t>(sizeof(Scalar))}, v.data(), base);
}

std::string shape_str(py::ssize_t r, py::ssize_t c) {
  return "(" + std::to_string(r) + ", " + std::to_string(c) + ")";
}

void assign(MatrixXd& dst, py::handle value, const std::string& where) {
  auto a = py::array_t<double, py::array::forcecast>::ensure(value);
  if (!a) throw py::value_error(where + ": expected a numeric 2-D array");
  const py::ssize_t r = dst.rows(), c = dst.cols();
  const bool empty = r * c == 0 && a.size() == 0;
  if (!empty && (a.ndim() != 2 || a.shape(0) != r || a.shape(1) != c)) {
    std::ostringstream got;
    got << "(";
    for (py::ssize_t i = 0; i < a.ndim(); ++i) got << (i ? ", " : "") << a.shape(i);
    got << (a.ndim() == 1 ? ",)" : ")");
    throw py::value_error(where + ": expected shape " + shape_str(r, c) + ", got " + got.str());
  }
  if (!empty) dst = a.cast<MatrixXd>();
}
template <class Vec>
void assign(Vec& dst, py::handle value, const std::string& where) {
  using Scalar = typename Vec::Scalar;
  auto a = py::array_t<Scalar, py::array::forcecast>::ensure(value);
  if (!a) throw py::value_error(where + ": expected a numeric 1-D array");
  const py::ssize_t n = dst.size();
  const bool ok = (a.ndim() == 1 && a.shape(0) == n) || (n == 0 && a.size() == 0);
  if (!ok)
    throw py::value_error(where + ": expected " + std::to_string(n) + " entries, got shape with " +
                          std::to_string(a.size()) + " entries (ndim " + std::to_string(a.ndim()) +
                          ")");
  for (py::ssize_t i = 0; i < n; ++i) dst(i) = a.at(i);
}

// List property `name` and method `set_<name>(k, value)` for a std::vector<E> member.
template <class T, class E>
void def_list(py::class_<T>& cls, const char* name, std::vector<E> T::*member, const char* doc) {
  const std::string nm = name;
  const std::string owner = cls.attr("__name__").template cast<std::string>();
  cls.def_property(
      name,
      [member](py::object self) {
        T& obj = self.cast<T&>();
        py::list out;
        for (auto& e : obj.*member) out.append(view(e, self));
        return out;
      },
      [member, nm, owner](T& obj, py::sequence seq) {
        auto& vec = obj.*member;
        if (static_cast<size_t>(py::len(seq)) != vec.size())
          throw py::value_error(owner + "." + nm + ": expected a list of " +
                                std::to_string(vec.size()) + " arrays, got " +
                                std::to_string(py::len(seq)));
        std::vector<E> tmp = vec;  // all or nothing
        for (size_t k = 0; k < tmp.size(); ++k)
          assign(tmp[k], seq[k], owner + "." + nm + "[" + std::to_string(k) + "]");
        vec.swap(tmp);
      },
      doc);
  cls.def(("set_" + nm).c_str(),
          [member, nm, owner](T& obj, int k, py::object value) {
            auto& vec = obj.*member;
            if (k < 0) k += static_cast<int>(vec.size());
            if (k < 0 || static_cast<size_t>(k) >= vec.size())
              throw py::index_error(owner + "." + nm + ": node " + std::to_string(k) +
                                    " out of range [0, " + std::to_string(vec.size()) + ")");
            assign(vec[k], value, owner + "." + nm + "[" + std::to_string(k) + "]");
          },
          py::arg("k"), py::arg("value"),
          ("Copy `value` into " + nm + "[k] (shape checked).").c_str());
}

std::string dims_repr(const OcpQpDims& d) {
  auto list = [](const std::vector<int>& v) {
    std::string s = "[";
    for (size_t i = 0; i < v.size(); ++i) s += (i ? ", " : "") + std::to_string(v[i]);
    return s + "]";
  };
  return "OcpQpDims(N=" + std::to_string(d.N) + ", nx=" + list(d.nx) + ", nu=" + list(d.nu) +
         ", nbx=" + list(d.nbx) + ", nbu=" + list(d.nbu) + ", ng=" + list(d.ng) +
         ", ns=" + list(d.ns) + ")";
}

// ---- testing hooks of the dense kernels (ocp_qp_kernels.hpp) on unpadded numpy arrays -------

using qp_kernels::DenseKernels;
using qp_kernels::pad4;
using RowsPadded = Eigen::MatrixXd;  // column-major, rows padded with zeros to a multiple of 4

// The kernels the solver uses for a node of shape (nu, nx, nx1): compiled for the sizes of the
// vehicles' inner nodes, else run-time sizes.
const DenseKernels& kernel_set(bool generic, int nu, int nx, int nx1) {
  return qp_kernels::kernels_for(nu, nx, nx1, generic);
}
RowsPadded padded(const Eigen::Ref<const MatrixXd>& m, Eigen::Index cols = -1) {
  RowsPadded p = RowsPadded::Zero(pad4(static_cast<int>(m.rows())), cols < 0 ? m.cols() : cols);
  p.topLeftCorner(m.rows(), m.cols()) = m;
  return p;
}
void need(bool ok, const char* what) {
  if (!ok) throw py::value_error(std::string("qp kernel hook: ") + what);
}
// The arguments of the syrk hooks: M n x n, U n x k, the optional column ranges of U's row
// blocks. Returns n.
int check_syrk_args(const Eigen::Ref<const MatrixXd>& M, const Eigen::Ref<const MatrixXd>& U,
                    const std::optional<Eigen::VectorXi>& lo,
                    const std::optional<Eigen::VectorXi>& hi) {
  need(M.rows() == M.cols() && U.rows() == M.rows(), "M n x n, U n x k");
  const int n = static_cast<int>(M.rows()), blocks = pad4(n) / 4;
  need(lo.has_value() == hi.has_value() && (!lo || (lo->size() == blocks && hi->size() == blocks)),
       "lo and hi: both or neither, one entry per 4-row block");
  return n;
}

// The element-wise kernels (qp_kernels::VectorKernels) on numpy vectors of one length.
const qp_kernels::VectorKernels& vk(bool generic) { return qp_kernels::vector_kernels(generic); }
int same_size(std::initializer_list<const VectorXd*> v) {
  const Eigen::Index n = (*v.begin())->size();
  for (const VectorXd* x : v) need(x->size() == n, "vectors of one length");
  return static_cast<int>(n);
}

void bind_vector_hooks(py::module_& m) {
  m.def(
      "_qpk_step",
      [](const VectorXd& t, const VectorXd& dt, const VectorXd& l, const VectorXd& dl,
         bool generic) {
        const int n = same_size({&t, &dt, &l, &dl});
        return vk(generic).step(n, t.data(), dt.data(), l.data(), dl.data());
      },
      py::arg("t"), py::arg("dt"), py::arg("l"), py::arg("dl"), py::arg("generic") = false,
      "Testing hook: the largest a <= 1 with t + a dt >= 0 and l + a dl >= 0.");
  m.def(
      "_qpk_update_ineq",
      [](double a, const VectorXd& dl, const VectorXd& dt, const VectorXd& msk, VectorXd l,
         VectorXd t, bool generic) {
        const int n = same_size({&dl, &dt, &msk, &l, &t});
        VectorXd tinv(n), W(n), rc(n);
        double out[3];
        vk(generic).update_ineq(n, a, dl.data(), dt.data(), msk.data(), l.data(), t.data(),
                                tinv.data(), W.data(), rc.data(), out);
        return py::make_tuple(l, t, tinv, W, rc, py::make_tuple(out[0], out[1], out[2]));
      },
      py::arg("a"), py::arg("dl"), py::arg("dt"), py::arg("mask"), py::arg("l"), py::arg("t"),
      py::arg("generic") = false,
      "Testing hook: (l, t, 1/t, l/t, l t, (max l t, sum l t, max l)) after the step a.");
  m.def(
      "_qpk_comp_after",
      [](double a, const VectorXd& dl, const VectorXd& dt, const VectorXd& msk, const VectorXd& l,
         const VectorXd& t, bool generic) {
        const int n = same_size({&dl, &dt, &msk, &l, &t});
        return vk(generic).comp_after(n, a, dl.data(), dt.data(), msk.data(), l.data(), t.data());
      },
      py::arg("a"), py::arg("dl"), py::arg("dt"), py::arg("mask"), py::arg("l"), py::arg("t"),
      py::arg("generic") = false, "Testing hook: update_ineq's max l t after the step a, alone.");
  m.def(
      "_qpk_ineq_state",
      [](const VectorXd& l, const VectorXd& t, bool generic) {
        const int n = same_size({&l, &t});
        VectorXd tinv(n), W(n), rc(n);
        double out[3];
        vk(generic).ineq_state(n, l.data(), t.data(), tinv.data(), W.data(), rc.data(), out);
        return py::make_tuple(tinv, W, rc, py::make_tuple(out[0], out[1], out[2]));
      },
      py::arg("l"), py::arg("t"), py::arg("generic") = false,
      "Testing hook: (1/t, l/t, l t, (max l t, sum l t, max |l|)).");
  m.def(
      "_qpk_scaled_comp",
      [](double sgn, const VectorXd& rc, const VectorXd& l, const VectorXd& r,
         const VectorXd& tinv, bool generic) {
        const int n = same_size({&rc, &l, &r, &tinv});
        VectorXd out(n);
        vk(generic).scaled_comp(n, sgn, rc.data(), l.data(), r.data(), tinv.data(), out.data());
        return out;
      },
      py::arg("s"), py::arg("rc"), py::arg("l"), py::arg("r"), py::arg("tinv"),
      py::arg("generic") = false, "Testing hook: s (rc + l r) tinv.");
  m.def(
      "_qpk_mu_after",
      [](double a, const VectorXd& l, const VectorXd& t, const VectorXd& dl, const VectorXd& dt,
         bool generic) {
        const int n = same_size({&l, &t, &dl, &dt});
        return vk(generic).mu_after(n, a, l.data(), t.data(), dl.data(), dt.data());
      },
      py::arg("a"), py::arg("l"), py::arg("t"), py::arg("dl"), py::arg("dt"),
      py::arg("generic") = false, "Testing hook: sum (l + a dl)(t + a dt).");
  m.def(
      "_qpk_corrector",
      [](double target, const VectorXd& dl, const VectorXd& dt, const VectorXd& msk,
         VectorXd rc, bool generic) {
        const int n = same_size({&dl, &dt, &msk, &rc});
        vk(generic).corrector(n, target, dl.data(), dt.data(), msk.data(), rc.data());
        return rc;
      },
      py::arg("target"), py::arg("dl"), py::arg("dt"), py::arg("mask"), py::arg("rc"),
      py::arg("generic") = false, "Testing hook: rc + dl dt - target mask.");
  m.def(
      "_qpk_axpy_scan",
      [](double a, const VectorXd& d, VectorXd x, bool generic) {
        const int n = same_size({&d, &x});
        const double scan = vk(generic).axpy_scan(n, a, d.data(), x.data());
        const double scan_d = vk(generic).scan(n, d.data()), amax = vk(generic).amax(n, d.data());
        return py::make_tuple(x, scan, scan_d, amax);
      },
      py::arg("a"), py::arg("d"), py::arg("x"), py::arg("generic") = false,
      "Testing hook: (x + a d, axpy's scan of d, scan of d, max |d|); a scan is 0 or NaN.");
}

void bind_kernel_hooks(py::module_& m) {
  m.def(
      "_qpk_syrk_add",
      [](const Eigen::Ref<const MatrixXd>& M, const Eigen::Ref<const MatrixXd>& U, bool generic,
         int nu, std::optional<Eigen::VectorXi> lo, std::optional<Eigen::VectorXi> hi) {
        const int n = check_syrk_args(M, U, lo, hi), np = pad4(n);
        RowsPadded Mp = padded(M, np), Up = padded(U);
        if (U.cols() > 0)
          kernel_set(generic, nu, n - nu, n - nu)
              .syrk_add(np, n, static_cast<int>(U.cols()), Up.data(), np, Mp.data(), np,
                        lo ? lo->data() : nullptr, hi ? hi->data() : nullptr);
        return MatrixXd(Mp.topLeftCorner(n, n).triangularView<Eigen::Lower>());
      },
      py::arg("M"), py::arg("U"), py::arg("generic") = false, py::arg("nu") = -1,
      py::arg("lo") = py::none(), py::arg("hi") = py::none(),
      "Testing hook: tril(M + U U') through the syrk kernel (of a node with nu inputs); lo, hi:\n"
      "the nonzero column range of each 4-row block of U (the sums skip the rest).");
  m.def(
      "_qpk_syrk_potrf",
      [](const Eigen::Ref<const MatrixXd>& M, const Eigen::Ref<const MatrixXd>& U, bool generic,
         int nu, std::optional<Eigen::VectorXi> lo, std::optional<Eigen::VectorXi> hi,
         std::optional<VectorXd> dg, bool from_h) {
        const int n = check_syrk_args(M, U, lo, hi), np = pad4(n);
        need(!dg || dg->size() == n, "dg: n entries");
        RowsPadded Mp = padded(M, np), Up = padded(U);
        VectorXd dgp = VectorXd::Zero(np);
        if (dg) dgp.head(n) = *dg;
        // from_h: M is the source H, the factor goes to a matrix of NaN (nothing read from it)
        RowsPadded out = from_h ? RowsPadded::Constant(np, np, std::nan("")) : Mp;
        const bool ok = kernel_set(generic, nu, n - nu, n - nu)
                            .syrk_potrf(np, n, static_cast<int>(U.cols()), Up.data(), np,
                                        out.data(), np, lo ? lo->data() : nullptr,
                                        hi ? hi->data() : nullptr, from_h ? Mp.data() : nullptr,
                                        dg ? dgp.data() : nullptr);
        return py::make_tuple(ok,
                              MatrixXd(out.topLeftCorner(n, n).triangularView<Eigen::Lower>()));
      },
      py::arg("M"), py::arg("U"), py::arg("generic") = false, py::arg("nu") = -1,
      py::arg("lo") = py::none(), py::arg("hi") = py::none(), py::arg("dg") = py::none(),
      py::arg("from_h") = false,
      "Testing hook: (ok, lower Cholesky factor of tril(M) + diag(dg) + U U') through the fused\n"
      "kernel; from_h: M is read as the kernel's H and the factor written elsewhere.");
  m.def(
      "_qpk_row_block_extents",
      [](const Eigen::Ref<const MatrixXd>& X) {
        const int r = static_cast<int>(X.rows()), rp = pad4(r);
        RowsPadded Xp = padded(X);
        Eigen::VectorXi ext(rp / 4);
        qp_kernels::row_block_extents(rp, static_cast<int>(X.cols()), Xp.data(), rp, ext.data());
        return ext;
      },
      py::arg("X"), "Testing hook: 1 + the last nonzero column of each 4-row block of X.");
  m.def(
      "_qpk_trmm",
      [](const Eigen::Ref<const MatrixXd>& X, const Eigen::Ref<const MatrixXd>& L, bool generic,
         int nu, std::optional<Eigen::VectorXi> ext) {
        need(L.rows() == L.cols() && X.cols() == L.rows(), "X r x m, L m x m");
        const int r = static_cast<int>(X.rows()), mm = static_cast<int>(L.rows()), rp = pad4(r);
        need(!ext || ext->size() == rp / 4, "ext: one entry per 4-row block of X");
        // NaN where the kernel must write (zeros included)
        RowsPadded Xp = padded(X), Lp = L,
                   Yp = RowsPadded::Constant(rp, mm, std::numeric_limits<double>::quiet_NaN());
        kernel_set(generic, nu, r - nu, mm)
            .trmm_rl(rp, mm, Xp.data(), rp, Lp.data(), mm, Yp.data(), rp,
                     ext ? ext->data() : nullptr);
        return MatrixXd(Yp.topRows(r));
      },
      py::arg("X"), py::arg("L"), py::arg("generic") = false, py::arg("nu") = -1,
      py::arg("ext") = py::none(),
      "Testing hook: X tril(L) through the trmm kernel (of a node with nu inputs); ext: the\n"
      "structure of X (row_block_extents).");
  m.def(
      "_qpk_transpose",
      [](const Eigen::Ref<const MatrixXd>& A, bool copy, bool generic, int nu) {
        const int r = static_cast<int>(A.rows()), c = static_cast<int>(A.cols());
        const MatrixXd Ac = A;  // leading dim r + 3 (not a multiple of 4) for the source
        MatrixXd src = MatrixXd::Zero(r + 3, c);
        src.topRows(r) = Ac;
        // The destination has 2 spare rows (leading dim not a multiple of 4), filled with 7 to
        // show that nothing outside the block is written.
        const int orows = copy ? r : c, ocols = copy ? c : r;
        MatrixXd dst = MatrixXd::Constant(orows + 2, ocols, 7.0);
        const DenseKernels& kk = kernel_set(generic, nu, 0, 0);
        const double scan = copy ? kk.copy(r, c, src.data(), r + 3, dst.data(), orows + 2)
                                 : kk.transpose(r, c, src.data(), r + 3, dst.data(), orows + 2);
        return py::make_tuple(dst, scan);
      },
      py::arg("A"), py::arg("copy") = false, py::arg("generic") = false, py::arg("nu") = -1,
      "Testing hook: (B, scan) with B = A' (copy: A) through the setup kernels, written into a\n"
      "buffer with 2 spare rows of 7; scan = sum(A * 0) (0, or NaN on a NaN/inf in A).");
  m.def(
      "_qpk_copy_tril",
      [](const Eigen::Ref<const MatrixXd>& M, bool generic, int nu) {
        need(M.rows() == M.cols(), "M n x n");
        const int n = static_cast<int>(M.rows()), np = pad4(n);
        RowsPadded Mp = padded(M, np);
        RowsPadded out = RowsPadded::Constant(np, np, 7.0);
        kernel_set(generic, nu, n - nu, n - nu).copy_tril(np, n, Mp.data(), out.data(), np);
        return MatrixXd(out);
      },
      py::arg("M"), py::arg("generic") = false, py::arg("nu") = -1,
      "Testing hook: the padded (4-row) copy of M on and below its diagonal 4 x 4 blocks, the\n"
      "rest of the output left at 7.");
  m.def(
      "_qpk_gemv",
      [](const Eigen::Ref<const MatrixXd>& A, const Eigen::Ref<const VectorXd>& x,
         const Eigen::Ref<const VectorXd>& y, bool trans, bool generic, int nu) {
        const int r = static_cast<int>(A.rows()), c = static_cast<int>(A.cols());
        need(x.size() == (trans ? r : c) && y.size() == (trans ? c : r), "sizes of x, y");
        const MatrixXd Ac = A;
        const VectorXd xc = x;
        VectorXd out = y;
        const DenseKernels& kk = kernel_set(generic, nu, r - nu, r - nu);  // nu < 0: run-time sizes
        if (trans)
          kk.gemv_t(r, c, Ac.data(), r, xc.data(), out.data());
        else
          kk.gemv_n(r, c, Ac.data(), r, xc.data(), out.data());
        return out;
      },
      py::arg("A"), py::arg("x"), py::arg("y"), py::arg("trans") = false,
      py::arg("generic") = false, py::arg("nu") = -1,
      "Testing hook: y + A x (trans: A' x, y ignored) through the general-row kernels.");
  m.def(
      "_qpk_potrf",
      [](const Eigen::Ref<const MatrixXd>& M, bool generic, int nu) {
        need(M.rows() == M.cols(), "M n x n");
        const int n = static_cast<int>(M.rows()), np = pad4(n);
        RowsPadded Mp = padded(M, np);
        const bool ok = kernel_set(generic, nu, n - nu, n - nu).potrf(np, n, Mp.data(), np);
        return py::make_tuple(ok,
                              MatrixXd(Mp.topLeftCorner(n, n).triangularView<Eigen::Lower>()));
      },
      py::arg("M"), py::arg("generic") = false, py::arg("nu") = -1,
      "Testing hook: (ok, lower Cholesky factor of tril(M)) through the potrf kernel.");
  m.def(
      "_qpk_stat",
      [](const MatrixXd& R, const MatrixXd& S, const MatrixXd& Q, const MatrixXd& BAt,
         const VectorXd& z, const VectorXd& pi, std::optional<VectorXd> pim,
         std::optional<VectorXd> g, bool generic, bool zero_s) {
        const int nu = static_cast<int>(R.rows()), nx = static_cast<int>(Q.rows());
        const int nz = nu + nx, nx1 = static_cast<int>(BAt.cols());
        need(S.rows() == nu && S.cols() == nx && BAt.rows() == nz && z.size() == nz &&
                 pi.size() == nx1 && (!pim || pim->size() == nx) && (!g || g->size() == nz),
             "sizes of R, S, Q, BAt, z, pi, pim, g");
        RowsPadded Bp = padded(BAt);
        VectorXd out = VectorXd::Zero(nz);
        kernel_set(generic, nu, nx, nx1).stat(nu, nx, nx1, R.data(), zero_s ? nullptr : S.data(), Q.data(), Bp.data(),
                                 pad4(nz), z.data(), pi.data(), pim ? pim->data() : nullptr,
                                 g ? g->data() : nullptr, out.data(), false);
        return out;
      },
      py::arg("R"), py::arg("S"), py::arg("Q"), py::arg("BAt"), py::arg("z"), py::arg("pi"),
      py::arg("pim") = py::none(), py::arg("g") = py::none(), py::arg("generic") = false,
      py::arg("zero_s") = false,
      "Testing hook: H z + g + BAt pi - [0; pim] through the stat kernel (tril of R, Q read);\n"
      "zero_s: S passed as null (= 0).");
  m.def(
      "_qpk_dyn",
      [](const MatrixXd& BAt, const VectorXd& z, const VectorXd& b, const VectorXd& xn,
         bool generic) {
        const int nz = static_cast<int>(BAt.rows()), nx1 = static_cast<int>(BAt.cols());
        need(z.size() == nz && b.size() == nx1 && xn.size() == nx1, "sizes of BAt, z, b, xn");
        RowsPadded Bp = padded(BAt);
        VectorXd out = VectorXd::Zero(nx1);
        kernel_set(generic, nz - nx1, nx1, nx1).dyn(nz, nx1, Bp.data(), pad4(nz), z.data(), b.data(), xn.data(),
                                out.data(), false);
        return out;
      },
      py::arg("BAt"), py::arg("z"), py::arg("b"), py::arg("xn"), py::arg("generic") = false,
      "Testing hook: BAt' z + b - xn through the dyn kernel.");
  m.def(
      "_qpk_back",
      [](const MatrixXd& L, VectorXd h, int nu, const MatrixXd& Lp, const VectorXd& req,
         const VectorXd& p1, const MatrixXd& BAt, bool generic, bool product) {
        const int nz = static_cast<int>(L.rows()), nx1 = static_cast<int>(Lp.rows());
        need(L.cols() == nz && h.size() == nz && nu >= 0 && nu <= nz && Lp.cols() == nx1 &&
                 req.size() == nx1 && p1.size() == nx1 && BAt.rows() == nz &&
                 BAt.cols() == nx1,
             "sizes of L, h, nu, Lp, req, p1, BAt");
        RowsPadded Lpad = padded(L, pad4(nz)), Bp = padded(BAt);
        const MatrixXd BLp = BAt * Lp.triangularView<Eigen::Lower>();
        RowsPadded BLpp = padded(BLp);
        VectorXd t1(nx1), t2(nx1);
        kernel_set(generic, nu, nz - nu, nx1)
            .back(nz, nu, Lpad.data(), pad4(nz), h.data(), nx1, Lp.data(), nx1, req.data(),
                  p1.data(), Bp.data(), pad4(nz), t1.data(), t2.data(),
                  product ? BLpp.data() : nullptr);
        return h;
      },
      py::arg("L"), py::arg("h"), py::arg("nu"), py::arg("Lp"), py::arg("req"), py::arg("p1"),
      py::arg("BAt"), py::arg("generic") = false, py::arg("product") = false,
      "Testing hook: the backward Riccati sweep of one node (ocp_qp_kernels.hpp), returns h;\n"
      "product: with BAt Lp given (the solver's way).");
  m.def(
      "_qpk_fwd",
      [](const MatrixXd& L, const VectorXd& h, VectorXd dz, int nu, const MatrixXd& Lp,
         const VectorXd& req, const VectorXd& p1, const MatrixXd& BAt, bool generic, bool duals) {
        const int nz = static_cast<int>(L.rows()), nx1 = static_cast<int>(Lp.rows());
        need(L.cols() == nz && h.size() == nz && dz.size() == nz && nu >= 0 && nu <= nz &&
                 Lp.cols() == nx1 && req.size() == nx1 && p1.size() == nx1 &&
                 BAt.rows() == nz && BAt.cols() == nx1,
             "sizes of L, h, dz, nu, Lp, req, p1, BAt");
        RowsPadded Lpad = padded(L, pad4(nz)), Bp = padded(BAt);
        VectorXd dxn(nx1), dpi = VectorXd::Constant(nx1, 7.0), t1(nx1);  // 7: left as it was
        kernel_set(generic, nu, nz - nu, nx1)
            .fwd(nz, nu, Lpad.data(), pad4(nz), h.data(), dz.data(), nx1, Lp.data(), nx1,
                 req.data(), p1.data(), Bp.data(), pad4(nz), dxn.data(),
                 duals ? dpi.data() : nullptr, t1.data());
        return py::make_tuple(dz, dxn, dpi);
      },
      py::arg("L"), py::arg("h"), py::arg("dz"), py::arg("nu"), py::arg("Lp"), py::arg("req"),
      py::arg("p1"), py::arg("BAt"), py::arg("generic") = false, py::arg("duals") = true,
      "Testing hook: the forward Riccati sweep of one node, returns (dz, dxn, dpi); duals false:\n"
      "dpi not computed (returned as 7s).");
  m.def(
      "_qpk_duals",
      [](const MatrixXd& Lp, const VectorXd& dxn, const VectorXd& p1, int nu, int nx,
         bool generic) {
        const int nx1 = static_cast<int>(Lp.rows());
        need(Lp.cols() == nx1 && dxn.size() == nx1 && p1.size() == nx1 && nu >= 0 && nx >= 0,
             "sizes of Lp, dxn, p1, nu, nx");
        VectorXd dpi(nx1), t1(nx1);
        kernel_set(generic, nu, nx, nx1)
            .duals(nx1, Lp.data(), nx1, dxn.data(), p1.data(), dpi.data(), t1.data());
        return dpi;
      },
      py::arg("Lp"), py::arg("dxn"), py::arg("p1"), py::arg("nu"), py::arg("nx"),
      py::arg("generic") = false,
      "Testing hook: fwd's multipliers alone, Lp Lp' dxn + p1 (the kernels of shape nu, nx).");
  bind_vector_hooks(m);
}

}  // namespace

void bind_qp(py::module_& m) {
  bind_kernel_hooks(m);
  py::enum_<QpStatus>(m, "QpStatus", "Outcome of OcpQpSolver.solve.")
      .value("Solved", QpStatus::Solved)
      .value("MaxIterations", QpStatus::MaxIterations)
      .value("Infeasible", QpStatus::Infeasible)
      .value("NumericalError", QpStatus::NumericalError)
      .value("InvalidInput", QpStatus::InvalidInput);

  m.def("_qp_kernels", &ocp_qp_kernels, py::arg("force_generic") = false,
        "Testing hook: the dense kernels in use ('avx2-fma' or 'generic'); True forces generic.");

  py::class_<OcpQpDims>(m, "OcpQpDims", "Sizes of an OCP-QP (per-node lists have N+1 entries).")
      .def(py::init([](int N, std::vector<int> nx, std::vector<int> nu, std::vector<int> nbx,
                       std::vector<int> nbu, std::vector<int> ng, std::vector<int> ns) {
             OcpQpDims d;
             d.N = N;
             d.nx = std::move(nx);
             d.nu = std::move(nu);
             d.nbx = std::move(nbx);
             d.nbu = std::move(nbu);
             d.ng = std::move(ng);
             d.ns = std::move(ns);
             return d;
           }),
           py::arg("N") = 0, py::arg("nx") = std::vector<int>{}, py::arg("nu") = std::vector<int>{},
           py::arg("nbx") = std::vector<int>{}, py::arg("nbu") = std::vector<int>{},
           py::arg("ng") = std::vector<int>{}, py::arg("ns") = std::vector<int>{})
      .def_readwrite("N", &OcpQpDims::N)
      .def_readwrite("nx", &OcpQpDims::nx)
      .def_readwrite("nu", &OcpQpDims::nu)
      .def_readwrite("nbx", &OcpQpDims::nbx)
      .def_readwrite("nbu", &OcpQpDims::nbu)
      .def_readwrite("ng", &OcpQpDims::ng)
      .def_readwrite("ns", &OcpQpDims::ns)
      .def("validate", &OcpQpDims::validate, "Raise ValueError if the sizes are inconsistent.")
      .def("__eq__", [](const OcpQpDims& a, const OcpQpDims& b) { return a == b; })
      .def("__repr__", &dims_repr);

  py::class_<OcpQp> qp(m, "OcpQp", "OCP-QP data; lists of numpy views into the C++ storage.");
  qp.def(py::init<const OcpQpDims&>(), py::arg("dims"))
      .def_property_readonly("dims", [](const OcpQp& q) { return q.dims; });
  def_list(qp, "A", &OcpQp::A, "x_{k+1} = A x_k + B u_k + b, k < N");
  def_list(qp, "B", &OcpQp::B, "");
  def_list(qp, "b", &OcpQp::b, "");
  def_list(qp, "Q", &OcpQp::Q, "state Hessian (lower triangle read)");
  def_list(qp, "S", &OcpQp::S, "cross term u'S x, nu x nx");
  def_list(qp, "R", &OcpQp::R, "input Hessian (lower triangle read)");
  def_list(qp, "q", &OcpQp::q, "");
  def_list(qp, "r", &OcpQp::r, "");
  def_list(qp, "idxbx", &OcpQp::idxbx, "boxed state components");
  def_list(qp, "idxbu", &OcpQp::idxbu, "boxed input components");
  def_list(qp, "lbx", &OcpQp::lbx, "");
  def_list(qp, "ubx", &OcpQp::ubx, "");
  def_list(qp, "lbu", &OcpQp::lbu, "");
  def_list(qp, "ubu", &OcpQp::ubu, "");
  def_list(qp, "C", &OcpQp::C, "lg <= C x + D u <= ug");
  def_list(qp, "D", &OcpQp::D, "");
  def_list(qp, "lg", &OcpQp::lg, "");
  def_list(qp, "ug", &OcpQp::ug, "");
  def_list(qp, "idxs", &OcpQp::idxs, "soft rows (indices into the ng general rows)");
  def_list(qp, "Zl", &OcpQp::Zl, "");
  def_list(qp, "Zu", &OcpQp::Zu, "");
  def_list(qp, "zl", &OcpQp::zl, "");
  def_list(qp, "zu", &OcpQp::zu, "");

  py::class_<OcpQpSolution> sol(m, "OcpQpSolution", "Primal-dual solution (and warm-start guess).");
  sol.def(py::init<const OcpQpDims&>(), py::arg("dims"))
      .def_readwrite("objective", &OcpQpSolution::objective);
  def_list(sol, "x", &OcpQpSolution::x, "");
  def_list(sol, "u", &OcpQpSolution::u, "");
  def_list(sol, "pi", &OcpQpSolution::pi, "dynamics multipliers, k < N");
  def_list(sol, "lam_lbx", &OcpQpSolution::lam_lbx, "");
  def_list(sol, "lam_ubx", &OcpQpSolution::lam_ubx, "");
  def_list(sol, "lam_lbu", &OcpQpSolution::lam_lbu, "");
  def_list(sol, "lam_ubu", &OcpQpSolution::lam_ubu, "");
  def_list(sol, "lam_lg", &OcpQpSolution::lam_lg, "");
  def_list(sol, "lam_ug", &OcpQpSolution::lam_ug, "");
  def_list(sol, "sl", &OcpQpSolution::sl, "");
  def_list(sol, "su", &OcpQpSolution::su, "");
  def_list(sol, "lam_ls", &OcpQpSolution::lam_ls, "multipliers of sl >= 0");
  def_list(sol, "lam_us", &OcpQpSolution::lam_us, "multipliers of su >= 0");

  py::class_<QpSettings>(m, "QpSettings")
      .def(py::init<>())
      .def_readwrite("max_iter", &QpSettings::max_iter)
      .def_readwrite("tol_stat", &QpSettings::tol_stat)
      .def_readwrite("tol_eq", &QpSettings::tol_eq)
      .def_readwrite("tol_ineq", &QpSettings::tol_ineq)
      .def_readwrite("tol_comp", &QpSettings::tol_comp)
      .def_readwrite("reg", &QpSettings::reg)
      .def_readwrite("warm_start", &QpSettings::warm_start)
      .def_readwrite("mu0", &QpSettings::mu0)
      .def_readwrite("mu0_min", &QpSettings::mu0_min)
      .def_readwrite("mehrotra_start", &QpSettings::mehrotra_start)
      .def_readwrite("warm_duals", &QpSettings::warm_duals)
      .def_readwrite("warm_floor", &QpSettings::warm_floor)
      .def_readwrite("warm_adapt", &QpSettings::warm_adapt)
      .def_readwrite("warm_floor_min", &QpSettings::warm_floor_min)
      .def_readwrite("warm_mu", &QpSettings::warm_mu)
      .def_readwrite("warm_restart_alpha", &QpSettings::warm_restart_alpha)
      .def_readwrite("tau", &QpSettings::tau)
      .def_readwrite("infeas_tol", &QpSettings::infeas_tol)
      .def_readwrite("infeas_dual", &QpSettings::infeas_dual)
      .def_readwrite("gondzio_max", &QpSettings::gondzio_max)
      .def_readwrite("itref_max", &QpSettings::itref_max)
      .def_readwrite("itref_mu", &QpSettings::itref_mu)
      .def_readwrite("check_input", &QpSettings::check_input)
      .def_readwrite("estimate_residuals", &QpSettings::estimate_residuals)
      .def_readwrite("trial_step", &QpSettings::trial_step)
      .def_readwrite("exploit_structure", &QpSettings::exploit_structure);

  py::class_<QpStats>(m, "QpStats")
      .def(py::init<>())
      .def_readonly("status", &QpStats::status)
      .def_readonly("iterations", &QpStats::iterations)
      .def_readonly("res_stat", &QpStats::res_stat)
      .def_readonly("res_eq", &QpStats::res_eq)
      .def_readonly("res_ineq", &QpStats::res_ineq)
      .def_readonly("res_comp", &QpStats::res_comp)
      .def_readonly("solve_time_us", &QpStats::solve_time_us)
      .def_readonly("mu", &QpStats::mu)
      .def_readonly("alpha", &QpStats::alpha)
      .def_readonly("refinements", &QpStats::refinements)
      .def_readonly("correctors", &QpStats::correctors)
      .def_readonly("restarts", &QpStats::restarts)
      .def_readonly("structured_nodes", &QpStats::structured_nodes)
      .def_readonly("trials", &QpStats::trials)
      .def_readonly("trials_kept", &QpStats::trials_kept)
      .def_readonly("affine_steps", &QpStats::affine_steps)
      .def("__repr__", [](const QpStats& s) {
        std::ostringstream o;
        o << "QpStats(status=" << to_string(s.status) << ", iterations=" << s.iterations
          << ", res_stat=" << s.res_stat << ", res_eq=" << s.res_eq << ", res_ineq=" << s.res_ineq
          << ", res_comp=" << s.res_comp << ", solve_time_us=" << s.solve_time_us << ")";
        return o.str();
      });

  py::class_<OcpQpSolver>(m, "OcpQpSolver", "Riccati-based Mehrotra interior-point OCP-QP solver.")
      .def(py::init<const OcpQpDims&, const QpSettings&>(), py::arg("dims"),
           py::arg("settings") = QpSettings())
      .def(
          "solve",
          [](OcpQpSolver& s, const OcpQp& qp, OcpQpSolution& sol) {
            if (qp.dims != s.dims())
              throw py::value_error("OcpQpSolver.solve: qp.dims " + dims_repr(qp.dims) +
                                    " differ from the solver's " + dims_repr(s.dims()));
            py::gil_scoped_release release;
            return s.solve(qp, sol);
          },
          py::arg("qp"), py::arg("sol"),
          "Solve in place into `sol`; returns the status (details in `stats`). Releases the GIL.")
      .def_property_readonly(
          "stats", [](const OcpQpSolver& s) { return s.stats(); },
          "Stats of the last solve (a copy).")
      .def_property(
          "settings", [](OcpQpSolver& s) -> QpSettings& { return s.settings(); },
          [](OcpQpSolver& s, const QpSettings& v) { s.settings() = v; },
          py::return_value_policy::reference_internal)
      .def_property_readonly("dims", [](const OcpQpSolver& s) { return s.dims(); })
      .def(
          "_solve_repeat",
          [](OcpQpSolver& s, const OcpQp& qp, OcpQpSolution& sol, int n) {
            py::gil_scoped_release release;
            QpStatus st = QpStatus::InvalidInput;
            for (int i = 0; i < n; ++i) st = s.solve(qp, sol);
            return st;
          },
          py::arg("qp"), py::arg("sol"), py::arg("n"),
          "Testing/benchmark hook: solve n times in C++ (allocation and timing checks).");
}

}  // namespace pcnmpc::bindings
