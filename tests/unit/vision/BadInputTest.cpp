// SPDX-License-Identifier: GPL-3.0-or-later
// Bad images and ROIs give a clear error, never a crash or a fake detection (issue 4).
#include <gtest/gtest.h>

#include "core/vision/Probe.h"
#include "core/vision/Spheres.h"
#include "core/vision/Tracking.h"

namespace umanip::vision {
namespace {

SphereDetectorParams params() {
  SphereDetectorParams p;
  p.expected_radius_px = 10;
  return p;
}

TEST(BadInput, EmptyImage) {
  auto d = detectSpheres(cv::Mat(), params());
  ASSERT_FALSE(d);
  EXPECT_EQ(d.error().code(), ErrorCode::InvalidArgument);
  EXPECT_NE(d.error().message().find("empty"), std::string::npos);
  EXPECT_FALSE(detectProbeTipTop(cv::Mat(), ProbeTopParams{}));
}

TEST(BadInput, WrongType) {
  for (int type : {CV_16UC1, CV_8UC3, CV_32FC1}) {
    auto d = detectSpheres(cv::Mat(100, 100, type, cv::Scalar::all(100)), params());
    ASSERT_FALSE(d);
    EXPECT_NE(d.error().message().find("CV_8UC1"), std::string::npos) << d.error().message();
  }
}

TEST(BadInput, AllBlackAndSaturated) {
  auto d = detectSpheres(cv::Mat(100, 100, CV_8U, cv::Scalar(0)), params());
  ASSERT_FALSE(d);
  EXPECT_NE(d.error().message().find("black"), std::string::npos);
  d = detectSpheres(cv::Mat(100, 100, CV_8U, cv::Scalar(255)), params());
  ASSERT_FALSE(d);
  EXPECT_NE(d.error().message().find("saturated"), std::string::npos);
  EXPECT_FALSE(detectProbeTipTop(cv::Mat(100, 100, CV_8U, cv::Scalar(255)), ProbeTopParams{}));
}

TEST(BadInput, RoiOutsideFrame) {
  const cv::Mat img(100, 100, CV_8U, cv::Scalar(200));
  for (cv::Rect r : {cv::Rect(90, 90, 20, 20), cv::Rect(-5, 0, 20, 20), cv::Rect(200, 200, 5, 5),
                     cv::Rect(10, 10, -3, 5)}) {
    auto d = detectSpheres(img, params(), r);
    ASSERT_FALSE(d);
    EXPECT_EQ(d.error().code(), ErrorCode::OutOfRange) << d.error().message();
  }
}

TEST(BadInput, BadParameters) {
  const cv::Mat img(100, 100, CV_8U, cv::Scalar(200));
  SphereDetectorParams p = params();
  p.threshold_fraction = 1.5;
  EXPECT_FALSE(detectSpheres(img, p));
  p = params();
  p.expected_radius_px = -1;
  EXPECT_FALSE(detectSpheres(img, p));
}

TEST(BadInput, TrackerRefusesBadFramesAndKeepsTracks) {
  SphereTracker t(params(), TrackerConfig{});
  auto r = t.step(cv::Mat(), 0.033, Eigen::Vector3d::Zero());
  ASSERT_FALSE(r);
  r = t.step(cv::Mat(100, 100, CV_8U, cv::Scalar(0)), 0.033, Eigen::Vector3d::Zero());
  ASSERT_FALSE(r);
  EXPECT_TRUE(t.tracks().empty());
}

}  // namespace
}  // namespace umanip::vision
