// SPDX-License-Identifier: GPL-3.0-or-later
// core/tasks/JacobianBootstrap.h's robustAffineFit, the bootstrap's outlier rule, on its nine
// stations written out here: a Jacobian of the fine camera at 4x (1.03 px/um turned by 2.4 deg),
// steps of 21.7 um, detections with 0.03 px of noise per coordinate (a seeded normal), and
// detections off along the probe's axis (u) by what the top-view detector did with a narrow
// search window (1.1-2.6 px). Least squares with the worst station dropped while it stood out by
// four times the median (the rule before) left J 1.2 % off on the simulator; the robust fit must
// recover J within four of the noise's standard deviations and name the stations it dropped. The
// three errors below lie on one plane with three good stations (the detector's error grew along
// u), the case where the least median alone took five stations for the six good ones.
#include <algorithm>
#include <cmath>
#include <memory>
#include <random>
#include <set>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <gtest/gtest.h>

#include "core/tasks/JacobianBootstrap.h"
#include "tests/unit/engine/TaskInputs.h"

namespace umanip {
namespace {

constexpr double kNoisePx = 0.03;
constexpr double kStepUm = 21.7;

struct Stations {
  Eigen::Matrix2d j;
  Eigen::Vector2d c{136.0, 241.0};
  Eigen::MatrixXd dp{9, 2};
  Eigen::MatrixXd px{9, 2};
  explicit Stations(unsigned seed) {
    const double a = 2.4 * 3.14159265358979323846 / 180.0;
    j << 1.03 * std::cos(a), -1.03 * std::sin(a), 1.03 * std::sin(a), 1.03 * std::cos(a);
    const double moves[9][2] = {{0, 0}, {1, 0},   {-1, 0}, {0, 1}, {0, -1},
                                {1, 1}, {-1, -1}, {1, -1}, {-1, 1}};
    std::mt19937 rng(seed);
    std::normal_distribution<double> noise(0.0, kNoisePx);
    for (int i = 0; i < 9; ++i) {
      dp.row(i) << kStepUm * moves[i][0], kStepUm * moves[i][1];
      const Eigen::Vector2d u = c + j * dp.row(i).transpose();
      px.row(i) << u.x() + noise(rng), u.y() + noise(rng);
    }
  }
  /// The least-squares sd of the Jacobian's entries over the stations kept: noise times the square
  /// root of the diagonal of (A^T A)^-1, A = [1 dp] (the largest of the two columns').
  double entrySd(const std::vector<bool>& keep) const {
    Eigen::MatrixXd A(0, 3);
    for (int i = 0; i < 9; ++i) {
      if (keep[static_cast<std::size_t>(i)]) {
        A.conservativeResize(A.rows() + 1, 3);
        A.row(A.rows() - 1) << 1.0, dp(i, 0), dp(i, 1);
      }
    }
    const Eigen::Matrix3d inv = (A.transpose() * A).inverse();
    return kNoisePx * std::sqrt(std::max(inv(1, 1), inv(2, 2)));
  }
};

TEST(BootstrapFit, RecoversTheJacobianWithThreeStationsOffAlongTheAxis) {
  for (unsigned seed = 1; seed <= 5; ++seed) {
    Stations s(seed);
    s.px(3, 0) += 1.09;  // (0, +1)
    s.px(4, 0) += 2.61;  // (0, -1)
    s.px(8, 0) += 2.11;  // (-1, +1)
    auto fit = robustAffineFit(s.dp, s.px, 0.15, 5);
    ASSERT_TRUE(fit) << fit.status().toString();
    EXPECT_EQ(fit->dropped, 3) << "seed " << seed;
    EXPECT_FALSE(fit->inlier[3]);
    EXPECT_FALSE(fit->inlier[4]);
    EXPECT_FALSE(fit->inlier[8]);
    EXPECT_LT((fit->jacobian - s.j).cwiseAbs().maxCoeff(), 4.0 * s.entrySd(fit->inlier))
        << "seed " << seed;
    EXPECT_LT((fit->offset_px - s.c).norm(), 4.0 * kNoisePx) << "seed " << seed;
    EXPECT_LE(fit->residual_max_px, fit->bound_px);
    // What least squares on all nine makes of it: J's u row off by more than four sd.
    Eigen::MatrixXd A(9, 3);
    A.col(0).setOnes();
    A.rightCols<2>() = s.dp;
    const Eigen::MatrixXd X = A.colPivHouseholderQr().solve(s.px);
    EXPECT_GT(std::abs(X(2, 0) - s.j(0, 1)), 4.0 * s.entrySd(std::vector<bool>(9, true)));
  }
}

TEST(BootstrapFit, KeepsEveryStationOfACleanRun) {
  Stations s(11);
  auto fit = robustAffineFit(s.dp, s.px, 0.15, 5);
  ASSERT_TRUE(fit) << fit.status().toString();
  EXPECT_EQ(fit->dropped, 0);
  EXPECT_DOUBLE_EQ(fit->bound_px, 0.15);  // the floor: 2.5 robust scales of 0.03 px is less
  EXPECT_LT((fit->jacobian - s.j).cwiseAbs().maxCoeff(), 4.0 * s.entrySd(fit->inlier));
}

TEST(BootstrapFit, RefusesStationsOnALineAndBadInput) {
  Stations s(3);
  Eigen::MatrixXd line = s.dp;
  line.col(1).setZero();  // every station on the x axis
  auto fit = robustAffineFit(line, s.px, 0.15, 5);
  ASSERT_FALSE(fit);
  EXPECT_NE(fit.status().message().find("span"), std::string::npos) << fit.status().toString();
  EXPECT_FALSE(robustAffineFit(s.dp.topRows(4), s.px.topRows(4), 0.15, 5));  // fewer than 5
  Eigen::MatrixXd nan = s.px;
  nan(2, 1) = std::nan("");
  EXPECT_FALSE(robustAffineFit(s.dp, nan, 0.15, 5));
  EXPECT_FALSE(robustAffineFit(s.dp, s.px, 0.0, 5));
}

/// The bootstrap stepped against an ideal stage (at its last commanded target by the next tick)
/// and camera (a frame each tick, exposed at the tick), the feature at c + J (p - home); at the
/// stations in `hidden` (0 home, then +x, -x, +y, -y, +x+y, -x-y, +x-y, -x+y: the bootstrap's
/// order) the locator says the tip is hidden (NotSupported), as the top-view detector does with
/// the probe's end against a sphere.
struct HiddenBench {
  Eigen::Matrix2d j{{2.0, 0.1}, {-0.15, 1.9}};
  Eigen::Vector2d c{400.0, 300.0};
  std::vector<double> home{1000.0, 2000.0, 50.0};
  std::vector<double> pos = home;
  std::set<int> hidden;

  /// The station the stage stands at, from the signs of its move from home.
  int station() const {
    const auto sign = [](double d) { return d > 1.0 ? 1 : (d < -1.0 ? -1 : 0); };
    const int sx = sign(pos[0] - home[0]), sy = sign(pos[1] - home[1]);
    const int order[9][2] = {{0, 0}, {1, 0},   {-1, 0}, {0, 1}, {0, -1},
                             {1, 1}, {-1, -1}, {1, -1}, {-1, 1}};
    for (int k = 0; k < 9; ++k) {
      if (order[k][0] == sx && order[k][1] == sy) {
        return k;
      }
    }
    return -1;
  }

  JacobianBootstrapConfig config() {
    JacobianBootstrapConfig cfg;
    cfg.frames_per_point = 1;
    cfg.locate = [this](const cv::Mat&, const cv::Rect&) -> Expected<Eigen::Vector2d> {
      if (hidden.count(station()) != 0) {
        return makeError(ErrorCode::NotSupported, "the tip is hidden");
      }
      const Eigen::Vector2d dp(pos[0] - home[0], pos[1] - home[1]);
      return Eigen::Vector2d(c + j * dp);
    };
    return cfg;
  }

  /// Runs to the end; the bootstrap's result.
  Expected<ImageJacobian> run(JacobianBootstrap& b) {
    TaskInputs in;
    double t_s = 0.0;
    std::uint64_t seq = 0;
    const auto ctx = [&] {
      t_s += 1.0 / 30.0;
      in.stages.record("probe", fromSeconds(t_s), pos);
      auto f = std::make_shared<Frame>();
      f->image = cv::Mat(8, 8, CV_8UC1, cv::Scalar(128));
      f->sequence = ++seq;
      f->timestamp = fromSeconds(t_s);
      f->exposure_us = 1000.0;
      in.frames["fine"] = f;
      return in.context(t_s);
    };
    if (Status st = b.start(ctx()); !st) {
      return st;
    }
    for (int i = 0; i < 3000 && !b.done(); ++i) {
      for (const StageCommand& cmd : b.step(ctx())) {
        if (cmd.kind == StageCommand::Kind::MoveAbsolute) {
          pos = cmd.values;
        }
      }
    }
    EXPECT_TRUE(b.done());
    return b.done() ? *b.result() : Expected<ImageJacobian>(makeError(ErrorCode::Internal, "no"));
  }
};

TEST(JacobianBootstrapHidden, PassesOverTwoStationsWhereTheTipIsHidden) {
  HiddenBench bench;
  bench.hidden = {3, 7};
  JacobianBootstrap b(bench.config());
  auto r = bench.run(b);
  ASSERT_TRUE(r) << r.error().toString();
  EXPECT_EQ(b.hidden(), 2);
  EXPECT_EQ(b.dropped(), 0);
  EXPECT_NEAR(((*r).leftCols<2>() - bench.j).norm(), 0.0, 1e-9);
}

TEST(JacobianBootstrapHidden, FailsOnAThirdHiddenStationOrAHiddenHome) {
  {
    HiddenBench bench;
    bench.hidden = {2, 4, 6};
    JacobianBootstrap b(bench.config());
    auto r = bench.run(b);
    ASSERT_FALSE(r);
    EXPECT_NE(r.error().message().find("hidden"), std::string::npos) << r.error().toString();
  }
  {
    HiddenBench bench;
    bench.hidden = {0};
    JacobianBootstrap b(bench.config());
    auto r = bench.run(b);
    ASSERT_FALSE(r);
    EXPECT_NE(r.error().message().find("hidden"), std::string::npos) << r.error().toString();
  }
  {
    // max_hidden 0: the first hidden station fails it, as before.
    HiddenBench bench;
    bench.hidden = {5};
    auto cfg = bench.config();
    cfg.max_hidden = 0;
    JacobianBootstrap b(cfg);
    auto r = bench.run(b);
    ASSERT_FALSE(r);
    EXPECT_EQ(b.hidden(), 0);
  }
}

}  // namespace
}  // namespace umanip
