// SPDX-License-Identifier: GPL-3.0-or-later
#include <gtest/gtest.h>

#include "core/control/InteractionMatrix.h"

namespace umanip {
namespace {

TEST(InteractionMatrix, MatchesA05WithZeroVzColumn) {
  WeakPerspectiveOptics o{2.0, 4.0, 5.0};
  auto l = pointInteractionMatrix(o, 10.0, -20.0, 30.0);
  ASSERT_TRUE(l);
  const InteractionMatrix& m = *l;
  EXPECT_DOUBLE_EQ(m(0, 0), 0.5);
  EXPECT_DOUBLE_EQ(m(1, 1), 0.4);
  EXPECT_DOUBLE_EQ(m(0, 1), 0.0);
  EXPECT_DOUBLE_EQ(m(1, 0), 0.0);
  EXPECT_DOUBLE_EQ(m(0, 2), 0.0);  // V_z: zero under weak perspective
  EXPECT_DOUBLE_EQ(m(1, 2), 0.0);
  EXPECT_DOUBLE_EQ(m(0, 3), 0.0);
  EXPECT_DOUBLE_EQ(m(0, 4), 0.5 * 30.0);
  EXPECT_DOUBLE_EQ(m(0, 5), -(5.0 / 4.0) * -20.0);
  EXPECT_DOUBLE_EQ(m(1, 3), -0.4 * 30.0);
  EXPECT_DOUBLE_EQ(m(1, 4), 0.0);
  EXPECT_DOUBLE_EQ(m(1, 5), (4.0 / 5.0) * 10.0);
}

TEST(InteractionMatrix, PredictsFiniteDifferenceOfProjection) {
  // Weak perspective u = M/sx X: a small translation dX moves u by M/sx dX.
  WeakPerspectiveOptics o{1.5, 4.7, 4.7};
  auto l = pointInteractionMatrix(o, 0.0, 0.0, 0.0);
  ASSERT_TRUE(l);
  Eigen::Matrix<double, 6, 1> vel;
  vel << 10.0, -4.0, 100.0, 0.0, 0.0, 0.0;
  Eigen::Vector2d du = *l * vel;
  EXPECT_NEAR(du.x(), 1.5 / 4.7 * 10.0, 1e-12);
  EXPECT_NEAR(du.y(), 1.5 / 4.7 * -4.0, 1e-12);
}

TEST(InteractionMatrix, RefusesBadOpticsNamingTheField) {
  auto l = pointInteractionMatrix({0.0, 4.7, 4.7}, 0, 0, 0);
  ASSERT_FALSE(l);
  EXPECT_EQ(l.error().code(), ErrorCode::InvalidArgument);
  EXPECT_NE(l.error().message().find("magnification"), std::string::npos);
  auto n = pointInteractionMatrix({1.0, 4.7, 4.7}, std::nan(""), 0, 0);
  ASSERT_FALSE(n);
  EXPECT_NE(n.error().message().find("u_px"), std::string::npos);
}

TEST(InteractionMatrix, StageJacobianAndPseudoInverse) {
  auto l = pointInteractionMatrix({2.0, 4.0, 4.0}, 0, 0, 0);
  ASSERT_TRUE(l);
  const double a = 0.3;  // stage rotated by a about the optical axis
  Eigen::Matrix<double, 3, Eigen::Dynamic> r(3, 3);
  r << std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a), 0, 0, 0, 1;
  ImageJacobian j = imageStageJacobian(*l, r);
  ASSERT_EQ(j.cols(), 3);
  EXPECT_TRUE(checkJacobian(j));
  auto pinv = pseudoInverse(j);
  EXPECT_TRUE((j * pinv).isApprox(Eigen::Matrix2d::Identity(), 1e-12));
  EXPECT_NEAR(pinv(2, 0), 0.0, 1e-12);  // no z motion: z is invisible
  ImageJacobian bad(2, 1);
  bad << 1.0, 0.0;
  EXPECT_FALSE(checkJacobian(bad));
  ImageJacobian nan(2, 2);
  nan << 1.0, 0.0, 0.0, std::nan("");
  EXPECT_NE(checkJacobian(nan).message().find("J(1,1)"), std::string::npos);
}

}  // namespace
}  // namespace umanip
