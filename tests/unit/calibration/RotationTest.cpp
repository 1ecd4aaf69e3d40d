// SPDX-License-Identifier: GPL-3.0-or-later
#include <cmath>

#include <Eigen/LU>
#include <gtest/gtest.h>

#include "core/calibration/Rotation.h"

namespace umanip::calib {
namespace {

constexpr double kDeg = M_PI / 180.0;

TEST(RotationTest, AnglesRoundTripInTheSimulatorsConvention) {
  // Rz(alpha) Ry(beta) Rx(gamma), element by element as printed under (4.7).
  const double a = 2.4 * kDeg, b = 0.9 * kDeg, g = -1.3 * kDeg;
  const Eigen::Matrix3d R = rotationFromAngles(a, b, g);
  EXPECT_NEAR(R(0, 0), std::cos(a) * std::cos(b), 1e-15);
  EXPECT_NEAR(R(0, 1), std::cos(a) * std::sin(b) * std::sin(g) - std::sin(a) * std::cos(g), 1e-15);
  EXPECT_NEAR(R(1, 2), std::sin(a) * std::sin(b) * std::cos(g) - std::cos(a) * std::sin(g), 1e-15);
  EXPECT_NEAR(R(2, 0), -std::sin(b), 1e-15);
  EXPECT_NEAR(R(2, 1), std::cos(b) * std::sin(g), 1e-15);
  const Eigen::Vector3d back = anglesFromRotation(R);
  EXPECT_NEAR(back(0), a, 1e-12);
  EXPECT_NEAR(back(1), b, 1e-12);
  EXPECT_NEAR(back(2), g, 1e-12);
  // The side camera's mounting (alpha near 180, gamma near -90) comes back modulo 360 degrees.
  const Eigen::Matrix3d S = rotationFromAngles(180.4 * kDeg, -1.2 * kDeg, -90.6 * kDeg);
  const Eigen::Vector3d s = anglesFromRotation(S);
  EXPECT_NEAR(std::remainder(s(0) - 180.4 * kDeg, 2 * M_PI), 0.0, 1e-12);
  EXPECT_NEAR(s(1), -1.2 * kDeg, 1e-12);
  EXPECT_NEAR(s(2), -90.6 * kDeg, 1e-12);
}

TEST(RotationTest, BlockGivesScaleAndBothTiltSolutions) {
  for (const Eigen::Vector3d& ang : {Eigen::Vector3d(2.4, 0.9, -1.3), Eigen::Vector3d(-30, 12, 5),
                                     Eigen::Vector3d(170, -8, 3), Eigen::Vector3d(45, 0, 0)}) {
    const Eigen::Matrix3d R = rotationFromAngles(ang(0) * kDeg, ang(1) * kDeg, ang(2) * kDeg);
    const double M = 3.6;
    auto sr = scaledRotationFromBlock(M * R.topLeftCorner<2, 2>());
    ASSERT_TRUE(sr) << sr.error().message();
    EXPECT_NEAR(sr->scale, M, 1e-12);
    // Both solutions reproduce the block, are proper rotations, and one of them is R.
    for (const Eigen::Matrix3d* c : {&sr->R, &sr->R_mirrored}) {
      EXPECT_NEAR((c->topLeftCorner<2, 2>() - R.topLeftCorner<2, 2>()).norm(), 0.0, 1e-12);
      EXPECT_NEAR((*c * c->transpose() - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-12);
      EXPECT_NEAR(c->determinant(), 1.0, 1e-12);
    }
    const double d = std::min((sr->R - R).norm(), (sr->R_mirrored - R).norm());
    EXPECT_LT(d, 1e-9) << ang.transpose();
    EXPECT_GE(sr->R(0, 2), 0.0) << "thesis convention r13 >= 0";
  }
}

TEST(RotationTest, RowsObserveTheTiltSign) {
  const Eigen::Matrix3d R = rotationFromAngles(-20 * kDeg, -3 * kDeg, 2 * kDeg);
  ASSERT_LT(R(0, 2), 0.0);  // the thesis convention would pick the wrong branch here
  Eigen::Matrix<double, 2, 3> B = 1.9 * R.topRows<2>();
  B(0, 0) += 1e-4;  // a little noise: the nearest scaled orthonormal rows are found
  auto sr = scaledRotationFromRows(B);
  ASSERT_TRUE(sr) << sr.error().message();
  EXPECT_NEAR(sr->scale, 1.9, 1e-4);
  EXPECT_LT((sr->R - R).norm(), 1e-4);
  EXPECT_NEAR(sr->R.determinant(), 1.0, 1e-12);
}

TEST(RotationTest, RefusesDegenerateBlocks) {
  Eigen::Matrix2d collinear;
  collinear << 1, 2, 2, 4;
  auto r = scaledRotationFromBlock(collinear);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message().find("rank < 2"), std::string::npos) << r.error().message();
  Eigen::Matrix2d bad = Eigen::Matrix2d::Identity();
  bad(1, 0) = std::nan("");
  EXPECT_FALSE(scaledRotationFromBlock(bad));
  EXPECT_FALSE(scaledRotationFromRows(Eigen::Matrix<double, 2, 3>::Zero()));
}

}  // namespace
}  // namespace umanip::calib
