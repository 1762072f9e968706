// Fixed-size RK4 of the multirotor model (paper eq. 2) with its sensitivities, for the numbers of
// propellers we fly (np 4, 6, 8). Internal: shared by platform.cpp (Platform::rk4, rk4_tangent)
// and rti.cpp (the QP's dynamics written straight from the compact tangent sensitivities).
#pragma once

#include <Eigen/Core>

#include "pcnmpc/platform.hpp"
#include "pcnmpc/so3.hpp"

namespace pcnmpc {
namespace detail {

// quat_to_matrix_homogeneous, inline (the same expression, the same result).
inline Matrix3d quat_matrix(const Eigen::Vector4d& q) {
  const double w = q[0];
  const Vector3d v = q.tail<3>();
  return (w * w - v.squaredNorm()) * Matrix3d::Identity() + 2.0 * v * v.transpose() +
         2.0 * w * so3::skew(v);
}

// Fixed-size RK4 with sensitivities for np propellers (paper eq. 2): no heap, no dynamic sizes.
// The Jacobian of eq. 2 has zero gamma rows and zero p columns, and d xdot / d u = [0; I]; so every
// stage sensitivity K_i = d k_i / d (x, u) has zero gamma rows in x and the rows I in u: only the
// first 13 rows are stored and multiplied (the gamma rows are added in closed form at the end).
template <int NP>
struct Rk4Fixed {
  static constexpr int NX = 13 + NP;
  using VecX = Eigen::Matrix<double, NX, 1>;
  using Kx = Eigen::Matrix<double, 13, NX>;
  using Ku = Eigen::Matrix<double, 13, NP>;
  using I = StateIndex;
  // The nonzero blocks of d xdot / d x (eq. 2), besides d pdot / d v = I.
  struct Jac {
    Eigen::Matrix4d qq;
    Eigen::Matrix<double, 4, 3> qw;
    Eigen::Matrix<double, 3, 4> vq;
    Eigen::Matrix<double, 3, NP> vg, wg;
    Matrix3d ww;
  };

  const PlatformParams& prm;
  const Matrix3d& Jinv;
  Eigen::Matrix<double, 3, NP> Gf, Gt;
  Eigen::Matrix<double, 3, NP> wg;  // d wdot / d gamma = J^-1 Gt: constant

  Rk4Fixed(const PlatformParams& p, const Matrix3d& Ji, const MatrixXd& gf, const MatrixXd& gt)
      : prm(p), Jinv(Ji), Gf(gf), Gt(gt) {
    wg.noalias() = Jinv * Gt;
  }

  // xdot at x (and the Jacobian blocks when jac): the formulas of Platform::dynamics.
  void dynamics(const VecX& x, const Eigen::Matrix<double, NP, 1>& u, VecX& xdot, Jac* jac) const {
    const Eigen::Vector4d q = x.template segment<4>(I::q);
    const double qw = q[0];
    const Vector3d qv = q.template tail<3>();
    const Vector3d v = x.template segment<3>(I::v);
    const Vector3d w = x.template segment<3>(I::w);
    const Eigen::Matrix<double, NP, 1> gamma = x.template tail<NP>();
    const Matrix3d& J = prm.inertia;
    const double m = prm.mass;
    const Vector3d f = Gf * gamma;
    const Vector3d tau = Gt * gamma;
    const Matrix3d R = quat_matrix(q);
    const Vector3d Jw = J * w;
    xdot.template segment<3>(I::p) = v;
    xdot[I::q] = -0.5 * qv.dot(w);
    xdot.template segment<3>(I::q + 1) = 0.5 * (qw * w + qv.cross(w));
    xdot.template segment<3>(I::v) = R * f / m - Vector3d(0.0, 0.0, prm.gravity);
    xdot.template segment<3>(I::w) = Jinv * (tau - w.cross(Jw));
    xdot.template tail<NP>() = u;
    if (!jac) return;
    Jac& a = *jac;
    a.qq(0, 0) = 0.0;
    a.qq.template block<1, 3>(0, 1) = -0.5 * w.transpose();
    a.qq.template block<3, 1>(1, 0) = 0.5 * w;
    a.qq.template block<3, 3>(1, 1) = -0.5 * so3::skew(w);
    a.qw.template topRows<1>() = -0.5 * qv.transpose();
    a.qw.template bottomRows<3>() = 0.5 * (qw * Matrix3d::Identity() + so3::skew(qv));
    const Vector3d dRf_dw = 2.0 * qw * f + 2.0 * qv.cross(f);
    const Matrix3d dRf_dv = -2.0 * f * qv.transpose() + 2.0 * qv.dot(f) * Matrix3d::Identity() +
                            2.0 * qv * f.transpose() - 2.0 * qw * so3::skew(f);
    a.vq.col(0) = dRf_dw / m;
    a.vq.template rightCols<3>() = dRf_dv / m;
    a.vg.noalias() = (R / m) * Gf;
    a.ww.noalias() = Jinv * (so3::skew(Jw) - so3::skew(w) * J);
    a.wg = wg;
  }

  // K_next = d xdot / d x (x: first stage, Kprev null) or J + c (J K) (x sensitivities)
  static void stage_x(const Jac& a, const Kx* Kprev, double c, Kx& K) {
    K.setZero();
    K.template block<3, 3>(I::p, I::v).setIdentity();
    K.template block<4, 4>(I::q, I::q) = a.qq;
    K.template block<4, 3>(I::q, I::w) = a.qw;
    K.template block<3, 4>(I::v, I::q) = a.vq;
    K.template block<3, NP>(I::v, I::gamma) = a.vg;
    K.template block<3, 3>(I::w, I::w) = a.ww;
    K.template block<3, NP>(I::w, I::gamma) = a.wg;
    if (!Kprev) return;
    const Kx& P = *Kprev;  // its gamma rows are zero
    K.template middleRows<3>(I::p) += c * P.template middleRows<3>(I::v);
    K.template middleRows<4>(I::q).noalias() +=
        (c * a.qq).lazyProduct(P.template middleRows<4>(I::q)) +
        (c * a.qw).lazyProduct(P.template middleRows<3>(I::w));
    K.template middleRows<3>(I::v).noalias() +=
        (c * a.vq).lazyProduct(P.template middleRows<4>(I::q));
    K.template middleRows<3>(I::w).noalias() +=
        (c * a.ww).lazyProduct(P.template middleRows<3>(I::w));
  }
  // K_next = J (c K) + B in u; the gamma rows of K are I (those of the result too).
  static void stage_u(const Jac& a, const Ku& P, double c, Ku& K) {
    K.template middleRows<3>(I::p) = c * P.template middleRows<3>(I::v);
    K.template middleRows<4>(I::q).noalias() =
        (c * a.qq).lazyProduct(P.template middleRows<4>(I::q)) +
        (c * a.qw).lazyProduct(P.template middleRows<3>(I::w));
    K.template middleRows<3>(I::v).noalias() =
        (c * a.vq).lazyProduct(P.template middleRows<4>(I::q)) + c * a.vg;
    K.template middleRows<3>(I::w).noalias() =
        (c * a.ww).lazyProduct(P.template middleRows<3>(I::w)) + c * a.wg;
  }

  // Tangent sensitivities (Platform::rk4_tangent). Only the columns dtheta, dw, dgamma and u of
  // the stage sensitivities G_i = d k_i / d (dx, u) change from stage to stage: the p columns are 0
  // (eq. 2 does not depend on p) and the v columns are d pdot / d v = [I 0 ...]' (their product
  // with J vanishes, J having zero p columns). The C = 6 + 2 np columns are stored transposed
  // (C x 13, column r = state row r: the gamma rows of G are 0 in x, I in u, and kept out), so
  // that the products with the blocks of J run along the C entries of a column.
  static constexpr int C = 6 + 2 * NP;
  using Sens = Eigen::Matrix<double, C, 13>;
  using Eq = Eigen::Matrix<double, 4, 3>;

  // G_1 = J E (+ d xdot / d u, whose first 13 rows are 0).
  static void tangent_first(const Jac& a, const Eq& E, Sens& G) {
    G.setZero();
    G.template block<3, 4>(0, I::q).noalias() = (a.qq * E).transpose();
    G.template block<3, 4>(3, I::q) = a.qw.transpose();
    G.template block<3, 3>(0, I::v).noalias() = (a.vq * E).transpose();
    G.template block<NP, 3>(6, I::v) = a.vg.transpose();
    G.template block<3, 3>(3, I::w) = a.ww.transpose();
    G.template block<NP, 3>(6, I::w) = a.wg.transpose();
  }
  // G_next = J (E + c G) (+ d xdot / d u) = c J G + G_1(J): the q rows of J act on the q and w rows
  // of G, the v rows on q, the w rows on w; the v rows of G are the only input of the p rows (J's
  // gamma columns see E + c G's gamma rows [0, I, c I], added with J E). One pass over the C
  // entries per output column, the coefficients broadcast.
  static void tangent_next(const Jac& a, const Eq& E, const Sens& P, double c, Sens& G) {
    const Eigen::Matrix4d qq = c * a.qq;
    const Eigen::Matrix<double, 4, 3> qw = c * a.qw;
    const Eigen::Matrix<double, 3, 4> vq = c * a.vq;
    const Matrix3d ww = c * a.ww;
    const auto Pq = [&](int j) { return P.col(I::q + j); };
    const auto Pw = [&](int j) { return P.col(I::w + j); };
    for (int r = 0; r < 3; ++r) G.col(I::p + r) = c * P.col(I::v + r);
    for (int r = 0; r < 4; ++r)  // qq has a zero diagonal; the product is cheaper kept whole
      G.col(I::q + r) = qq(r, 0) * Pq(0) + qq(r, 1) * Pq(1) + qq(r, 2) * Pq(2) +
                        qq(r, 3) * Pq(3) + qw(r, 0) * Pw(0) + qw(r, 1) * Pw(1) + qw(r, 2) * Pw(2);
    for (int r = 0; r < 3; ++r)
      G.col(I::v + r) =
          vq(r, 0) * Pq(0) + vq(r, 1) * Pq(1) + vq(r, 2) * Pq(2) + vq(r, 3) * Pq(3);
    for (int r = 0; r < 3; ++r)
      G.col(I::w + r) = ww(r, 0) * Pw(0) + ww(r, 1) * Pw(1) + ww(r, 2) * Pw(2);
    G.template block<3, 4>(0, I::q).noalias() += (a.qq * E).transpose();
    G.template block<3, 4>(3, I::q) += a.qw.transpose();
    G.template block<3, 3>(0, I::v).noalias() += (a.vq * E).transpose();
    G.template block<NP, 3>(6, I::v) += a.vg.transpose();
    G.template block<NP, 3>(6 + NP, I::v) += c * a.vg.transpose();
    G.template block<3, 3>(3, I::w) += a.ww.transpose();
    G.template block<NP, 3>(6, I::w) += a.wg.transpose();
    G.template block<NP, 3>(6 + NP, I::w) += c * a.wg.transpose();
  }

  // x_next and the tangent sensitivities in their compact form: S (C x 13) = (E + dt / 6
  // sum_i w_i G_i)' on the columns dtheta, dw, dgamma, u (rows of S) and the first 13 state rows
  // (columns of S). The rest of J_next_dx is constant: dp -> p is I, dv -> p is dt I, dv -> v is
  // I, dgamma -> gamma is I; J_next_u's gamma rows are dt I (write_tangent).
  void tangent(const Eigen::Ref<const VectorXd>& x_in, const Eigen::Ref<const VectorXd>& u_in,
               double dt, VecX& x_next, Sens& S) const {
    const VecX x = x_in;
    const Eigen::Matrix<double, NP, 1> u = u_in;
    const double h2 = 0.5 * dt, dt6 = dt / 6.0;
    // E on the quaternion rows: 0.5 L(q) [0; I3], L(q) b = q (x) b.
    const double qw = x[I::q], qx = x[I::q + 1], qy = x[I::q + 2], qz = x[I::q + 3];
    Eq E;
    E << -qx, -qy, -qz,  //
        qw, -qz, qy,     //
        qz, qw, -qx,     //
        -qy, qx, qw;
    E *= 0.5;
    VecX k, xs, acc;
    Jac a;
    Sens G[2];
    dynamics(x, u, k, &a);
    acc = k;
    tangent_first(a, E, G[0]);
    // J_next = E + dt / 6 sum_i w_i G_i.
    S = dt6 * G[0];
    const double cs[3] = {h2, h2, dt}, ws[3] = {2.0, 2.0, 1.0};
    for (int i = 0; i < 3; ++i) {
      xs = x + cs[i] * k;
      dynamics(xs, u, k, &a);
      acc += ws[i] * k;
      tangent_next(a, E, G[i % 2], cs[i], G[(i + 1) % 2]);
      S += (ws[i] * dt6) * G[(i + 1) % 2];
    }
    x_next = x + dt6 * acc;
    S.template block<3, 4>(0, I::q) += E.transpose();        // dtheta -> q
    S.template block<3, 3>(3, I::w).diagonal().array() += 1.0;  // dw -> w
  }

  // J_next_dx (NX x (12 + NP)) and J_next_u (NX x NP) from tangent()'s S.
  static void write_tangent(const Sens& S, double dt, Eigen::Ref<MatrixXd> Jdx,
                            Eigen::Ref<MatrixXd> Ju) {
    Jdx.template leftCols<3>().setZero();
    Jdx.template block<3, 3>(I::p, 0).setIdentity();
    Jdx.template block<13, 3>(0, 3) = S.template topRows<3>().transpose();
    Jdx.template middleCols<3>(6).setZero();
    Jdx.template block<3, 3>(I::p, 6).diagonal().setConstant(dt / 6.0 * 6.0);  // p' = v
    Jdx.template block<3, 3>(I::v, 6).setIdentity();
    Jdx.template block<13, 3 + NP>(0, 9) = S.template middleRows<3 + NP>(3).transpose();
    Jdx.template block<NP, 3>(13, 3).setZero();
    Jdx.template block<NP, 3 + NP>(13, 9).setZero();
    Jdx.template block<NP, NP>(13, 12).setIdentity();
    Ju.template topRows<13>() = S.template bottomRows<NP>().transpose();
    Ju.template bottomRows<NP>() = dt * Eigen::Matrix<double, NP, NP>::Identity();
  }

  void run(const Eigen::Ref<const VectorXd>& x_in, const Eigen::Ref<const VectorXd>& u_in,
           double dt, Eigen::Ref<VectorXd> x_next, MatrixXd* J_next_x, MatrixXd* J_next_u) const {
    const bool sens = J_next_x != nullptr || J_next_u != nullptr;
    const VecX x = x_in;
    const Eigen::Matrix<double, NP, 1> u = u_in;
    const double h2 = 0.5 * dt;
    VecX k, xs, acc;
    Jac a;
    Kx Kx_prev, Kx_cur, Sx;
    Ku Ku_prev, Ku_cur, Su;
    dynamics(x, u, k, sens ? &a : nullptr);
    acc = k;
    if (sens) {
      stage_x(a, nullptr, 0.0, Kx_prev);
      Ku_prev.setZero();
      Sx = Kx_prev;
      Su.setZero();
    }
    const double cs[3] = {h2, h2, dt}, ws[3] = {2.0, 2.0, 1.0};
    for (int i = 0; i < 3; ++i) {
      xs = x + cs[i] * k;
      dynamics(xs, u, k, sens ? &a : nullptr);
      acc += ws[i] * k;
      if (sens) {
        stage_x(a, &Kx_prev, cs[i], Kx_cur);
        stage_u(a, Ku_prev, cs[i], Ku_cur);
        Sx += ws[i] * Kx_cur;
        Su += ws[i] * Ku_cur;
        Kx_prev = Kx_cur;
        Ku_prev = Ku_cur;
      }
    }
    x_next = x + (dt / 6.0) * acc;
    if (J_next_x) {
      J_next_x->resize(NX, NX);
      J_next_x->setIdentity();
      J_next_x->template topRows<13>() += (dt / 6.0) * Sx;
    }
    if (J_next_u) {
      J_next_u->resize(NX, NP);
      J_next_u->template topRows<13>() = (dt / 6.0) * Su;
      J_next_u->template bottomRows<NP>() = dt * Eigen::Matrix<double, NP, NP>::Identity();
    }
  }
};

}  // namespace detail
}  // namespace pcnmpc
