// SPDX-License-Identifier: GPL-3.0-or-later
// The operator window on a LAB workstation, composed as micromanip composes it (the factory builds
// the lab config's devices, a real-time Session runs on them, the bridge and the window on top),
// with the loop closed for real: the fine camera is a GigE Vision fake camera on loopback whose
// image shows the probe where the GCS peer's stage is (GvProbeCamera.h), and the stage is a PI
// controller peer on 127.0.0.1 (GcsPeer.h) that moves its axes at VEL in wall-clock time. No
// simulator is in the loop: the window sees frames, its perception finds the tip by searching the
// image, a jog moves the stage and the tip follows, and a click on the fine view servoes the tip
// there (the first servo measures the image Jacobian by its bootstrap moves first). The truth is
// the test's camera model applied to the axis positions the peer reports, never the tracker.
// Real threads, sockets and wall-clock time on a shared machine: every wait is bounded and the
// assertions are on outcomes, not on timing.
#include <chrono>
#include <filesystem>
#include <optional>
#include <set>
#include <string>
#include <unistd.h>
#include <vector>

#include <Eigen/Core>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <QApplication>
#include <QElapsedTimer>
#include <QLabel>
#include <QSignalSpy>
#include <QTest>

#include "app/session/Session.h"
#include "app/workstation/WorkstationFactory.h"
#include "tests/aravis/GvProbeCamera.h"
#include "tests/pigcs/GcsPeer.h"
#include "ui/CameraWidget.h"
#include "ui/EngineBridge.h"
#include "ui/MainWindow.h"

namespace umanip {
namespace {

namespace fs = std::filesystem;
using namespace std::chrono_literals;

/// The ids of this process's threads now.
std::set<std::string> threadIds() {
  std::set<std::string> ids;
  for (const auto& e : fs::directory_iterator("/proc/self/task")) {
    ids.insert(e.path().filename().string());
  }
  return ids;
}

/// A lab config as a lab would write it: the fine camera by its Aravis id over GigE Vision only,
/// the probe stage on the PI controller (referenced on activation: a controller after power-up is
/// not).
nlohmann::json labConfig(const std::string& camera_id, int port) {
  nlohmann::json axes = nlohmann::json::array();
  for (const char* n : {"x", "y", "z"}) {
    axes.push_back({{"name", n},
                    {"id", std::to_string(axes.size() + 1)},
                    {"max_velocity_um_s", 1000.0},
                    {"min_increment_um", 0.05}});
  }
  return {{"workstation", {{"name", "Lab window test"}, {"backend", "lab"}}},
          {"lab",
           {{"cameras",
             {{"fine",
               {{"driver", "aravis"},
                {"device_id", camera_id},
                {"pixel_um", 4.65},
                {"interfaces", {"GigEVision"}}}}}},
            {"stages",
             {{"probe",
               {{"driver", "pigcs"},
                {"transport", "tcp"},
                {"host", "127.0.0.1"},
                {"port", port},
                {"timeout_ms", 1000},
                {"reference_on_activate", true},
                {"axes", axes}}}}}}}};
}

class LabWindowTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_TRUE(m_port.acquire(90s)) << m_port.why();
    const std::string tag = std::to_string(::getpid());
    m_dir = fs::temp_directory_path() / ("umanip_labwindow_" + tag);
    fs::remove_all(m_dir);
    // The threads each step starts (the peer's, the fake camera's, Aravis's stream and heartbeat
    // threads and the camera's acquisition thread): the teardown checks that they all ended.
    // The peer is not referenced, as a controller after power-up.
    noteThreads([&] { peer = std::make_unique<pigcs::test::GcsPeer>(); });
    noteThreads([&] {
      camera = std::make_unique<test::GvProbeCamera>(*peer, test::CameraModel{}, "LW" + tag);
    });
    ASSERT_TRUE(camera->running()) << "the GigE Vision fake camera did not start on 127.0.0.1";

    // As micromanip does: the one factory, a real-time session, one bridge, the window.
    const nlohmann::json config = labConfig(camera->deviceId(), peer->port());
    std::optional<Expected<BuiltWorkstation>> built_or;
    noteThreads([&] { built_or = buildWorkstation(config, 1, clockFor(config)); });
    auto& built = *built_or;
    ASSERT_TRUE(built) << built.status().toString();
    ASSERT_EQ(built->world, nullptr);  // real devices: no simulator anywhere
    SessionOptions so;
    so.pacing = SessionOptions::Pacing::RealTime;
    so.record = SessionOptions::Record::Folder;
    so.record_dir = m_dir / "record";
    so.store = SessionOptions::Store::Directory;  // empty: no Jacobian known at start
    so.store_dir = m_dir / "calibrations";
    auto opened = Session::open(config, std::move(built->devices), so);
    ASSERT_TRUE(opened) << opened.status().toString();
    session = std::move(*opened);
    ASSERT_TRUE(session->start().ok());
    bridge = std::make_unique<EngineBridge>(session->engine(), session->tasks());
    bridge->setFindProbeTip([this] { session->findProbeTip(); });
    window = std::make_unique<MainWindow>(
        MainWindow::SessionInfo{QString::fromStdString(session->name()), session->simulated(),
                                QString::fromStdString(session->recordDir().string())},
        bridge.get());
    window->resize(1400, 820);
    window->show();
    ASSERT_TRUE(QTest::qWaitForWindowExposed(window.get()));
    // The peer's, the fake camera's, Aravis's stream and heartbeat threads, the acquisition's.
    ASSERT_GE(m_started.size(), 5u);
  }

  void TearDown() override {
    closeAll();
    // Every thread the set-up started has ended: the GLib ones only end when the last reference
    // to their Aravis object goes (the std::threads are joined by their owners' destructors).
    // Library worker pools, Qt's QThreadPool and OpenCV's, live on by design: not the test's.
    for (const auto& id : m_started) {
      EXPECT_FALSE(fs::exists("/proc/self/task/" + id)) << "thread " << id << " still runs";
    }
    fs::remove_all(m_dir);
  }

  template <class F>
  void noteThreads(F&& f) {
    const auto before = threadIds();
    f();
    for (const auto& id : threadIds()) {
      if (!before.count(id)) {
        m_started.insert(id);
      }
    }
  }

  /// Window, bridge, session (engine joined, stages stopped, devices shut down), then the fake
  /// camera (its thread joined), then the peer it reads.
  void closeAll() {
    window.reset();
    bridge.reset();
    if (session) {
      EXPECT_TRUE(session->close().ok());
    }
    session.reset();
    camera.reset();
    peer.reset();
  }

  /// Runs the event loop (the bridge polls the engine, the window repaints) until pred holds, at
  /// most `limit`; true when it held.
  template <class Pred>
  bool waitFor(Pred pred, std::chrono::milliseconds limit) {
    QElapsedTimer t;
    t.start();
    while (!pred()) {
      if (t.elapsed() > limit.count()) {
        return false;
      }
      QTest::qWait(20);
    }
    return true;
  }

  /// The probe tip the window's snapshot shows, when tracked.
  std::optional<Eigen::Vector2d> shownTip() const {
    SnapshotPtr s = bridge->snapshot();
    if (!s) {
      return std::nullopt;
    }
    auto f = s->features.find("probe_tip");
    if (f == s->features.end() || !f->second.valid) {
      return std::nullopt;
    }
    return Eigen::Vector2d(f->second.position.u_px, f->second.position.v_px);
  }
  /// Waits (bounded) for the perception's image search to find the tip.
  bool waitForTip() {
    return waitFor([this] { return shownTip().has_value(); }, 20s);
  }
  /// The peer's axis positions in um (x, y, z).
  std::vector<double> peerUm() {
    auto p = peer->positionsMm();
    return {1000.0 * p.at("1"), 1000.0 * p.at("2"), 1000.0 * p.at("3")};
  }
  bool peerAt(const std::vector<double>& target_um, double tol_um) {
    const auto p = peerUm();
    for (std::size_t i = 0; i < p.size(); ++i) {
      if (std::abs(p[i] - target_um[i]) > tol_um) {
        return false;
      }
    }
    return true;
  }
  void clickFine(const Eigen::Vector2d& px) {
    CameraWidget* fine = window->view(QStringLiteral("fine"));
    ASSERT_TRUE(fine->hasImage());
    const QPointF w = fine->widgetFromImage(QPointF(px.x(), px.y()));
    QTest::mouseClick(fine, Qt::LeftButton, Qt::NoModifier, w.toPoint());
  }
  TaskId lastTaskId() const { return bridge->snapshot() ? bridge->snapshot()->task.id : 0; }
  /// Waits (bounded) for a task newer than `after` to end; its state (the last seen if none did).
  TaskState waitTaskEnded(TaskId after, std::chrono::milliseconds limit) {
    waitFor(
        [&] {
          const TaskState& t = bridge->snapshot()->task;
          return t.id > after && t.phase != TaskPhase::Running;
        },
        limit);
    return bridge->snapshot()->task;
  }
  /// Clicks `target` on the fine view with servo picking on; the image point the click landed on
  /// (the widget's pixels are coarser than the image's) and the ended task.
  std::pair<Eigen::Vector2d, TaskState> servoByClick(const Eigen::Vector2d& target) {
    window->servoClickAction()->setChecked(true);
    QSignalSpy clicked(window->view(QStringLiteral("fine")), &CameraWidget::clicked);
    const TaskId before = lastTaskId();
    clickFine(target);
    EXPECT_EQ(clicked.count(), 1);
    const Eigen::Vector2d at =
        clicked.count() == 1
            ? Eigen::Vector2d(clicked.at(0).at(0).toDouble(), clicked.at(0).at(1).toDouble())
            : target;
    return {at, waitTaskEnded(before, 90s)};
  }

  test::GvCameraPortLock m_port;
  std::set<std::string> m_started;  ///< ids of the threads the set-up started
  fs::path m_dir;
  std::unique_ptr<pigcs::test::GcsPeer> peer;
  std::unique_ptr<test::GvProbeCamera> camera;
  std::unique_ptr<Session> session;
  std::unique_ptr<EngineBridge> bridge;
  std::unique_ptr<MainWindow> window;
};

TEST_F(LabWindowTest, ShowsTheCameraAndFindsTheTipWhereTheStageIs) {
  EXPECT_FALSE(session->simulated());
  EXPECT_FALSE(window->windowTitle().contains(QStringLiteral("SIMULATED")));
  EXPECT_EQ(window->findChild<QLabel*>(QStringLiteral("simulated_label")), nullptr);
  EXPECT_TRUE(peer->axis("1").referenced);  // by the stage's activation (reference_on_activate)
  // The camera says which physical camera it is (the calibration store keys by it).
  const DeviceInfo& info = session->devices().cameras.at("fine")->info();
  EXPECT_EQ(info.vendor, "Aravis");
  EXPECT_EQ("Aravis-" + info.serial, camera->deviceId());
  // Frames: rendered by this test's fake camera (not some other camera on the machine), received
  // over GigE Vision, shown in the fine view.
  ASSERT_TRUE(waitFor(
      [this] {
        auto s = bridge->snapshot();
        return s && s->cameras.count("fine") && s->cameras.at("fine").frames_received >= 10 &&
               window->view(QStringLiteral("fine"))->hasImage();
      },
      20s))
      << "no frames in the fine view; rendered by the fake camera: " << camera->framesRendered();
  EXPECT_GE(camera->framesRendered(), 10u);
  const QImage& shown = window->view(QStringLiteral("fine"))->image();
  EXPECT_EQ(shown.width(), 512);
  EXPECT_EQ(shown.height(), 512);
  // The tip, found by searching the image, is where the model puts it for the peer's axes.
  ASSERT_TRUE(waitForTip()) << bridge->snapshot()->task.message;
  ASSERT_TRUE(waitFor(
      [this] {
        auto tip = shownTip();
        return tip && (*tip - camera->truthTipPx()).norm() < 1.0;
      },
      10s))
      << "tip shown at " << shownTip().value_or(Eigen::Vector2d::Zero()).transpose()
      << ", the model says " << camera->truthTipPx().transpose();
  // The window lists the stage's encoders as the peer reports them.
  auto s = bridge->snapshot();
  ASSERT_TRUE(s->stages.count("probe"));
  EXPECT_NEAR(s->stages.at("probe").position_um[0], 7500.0, 1.0);
}

TEST_F(LabWindowTest, AJogMovesTheStageAndTheTipFollowsIt) {
  ASSERT_TRUE(waitForTip());
  const std::vector<double> home = peerUm();
  const std::vector<double> target = {home[0] + 120.0, home[1] - 80.0, home[2] + 5.0};
  bridge->moveStage(QStringLiteral("probe"), target);
  ASSERT_TRUE(waitFor([&] { return peerAt(target, 0.01); }, 10s))
      << "the peer is at " << peerUm()[0] << ", " << peerUm()[1];
  // The image moved with the stage (by A * (120, -80) px, about 35 px) and the tracker with it.
  const Eigen::Vector2d want = camera->truthTipPx();
  EXPECT_GT((want - camera->model().tipPx(home[0], home[1])).norm(), 30.0);
  ASSERT_TRUE(waitFor(
      [&] {
        auto tip = shownTip();
        return tip && (*tip - want).norm() < 1.0;
      },
      10s))
      << "tip shown at " << shownTip().value_or(Eigen::Vector2d::Zero()).transpose()
      << ", the model says " << want.transpose();
  // A jog outside the controller's travel is refused by the soft limits, not clamped: the stage
  // stays where it is.
  QSignalSpy events(bridge.get(), &EngineBridge::engineEvent);
  bridge->moveStage(QStringLiteral("probe"), {16000.0, target[1], target[2]});
  ASSERT_TRUE(waitFor(
      [&] {
        for (const auto& e : events) {
          if (e.at(0).toString() == QStringLiteral("soft_limit_refused")) {
            return true;
          }
        }
        return false;
      },
      10s));
  EXPECT_TRUE(peerAt(target, 0.01));
}

TEST_F(LabWindowTest, AClickServoesTheTipThereMeasuringTheJacobianFirst) {
  ASSERT_TRUE(waitForTip());
  ASSERT_TRUE(bridge->snapshot()->jacobians.empty());
  QSignalSpy events(bridge.get(), &EngineBridge::engineEvent);
  auto bootstraps = [&events] {
    int n = 0;
    for (const auto& e : events) {
      n += e.at(0).toString() == QStringLiteral("jacobian_bootstrapped");
    }
    return n;
  };
  // First click: no Jacobian yet, so the servo measures one by nine small moves, then servoes.
  const Eigen::Vector2d first = camera->truthTipPx() + Eigen::Vector2d(80.0, 50.0);
  auto [at1, t1] = servoByClick(first);
  ASSERT_EQ(t1.name, "servo");
  ASSERT_EQ(t1.phase, TaskPhase::Succeeded) << t1.message;
  EXPECT_EQ(bootstraps(), 1);
  auto s = bridge->snapshot();
  ASSERT_EQ(s->jacobians.count({"fine", "probe"}), 1u);
  // The measured Jacobian is the camera's (the model's) to 3 %; z is not seen.
  const ImageJacobian& j = s->jacobians.at({"fine", "probe"});
  const Eigen::Matrix2d truth = camera->model().jacobian();
  EXPECT_LT((j.leftCols(2) - truth).norm(), 0.03 * truth.norm()) << j << "\nvs\n" << truth;
  // Settled where clicked, by the peer's own positions through the model: within the servo's 1 px
  // plus the detector's error.
  EXPECT_LT((camera->truthTipPx() - at1).norm(), 1.5)
      << "tip at " << camera->truthTipPx().transpose() << ", clicked " << at1.transpose();

  // Second click: the Jacobian is known now, no more bootstrap moves.
  const Eigen::Vector2d second = camera->truthTipPx() + Eigen::Vector2d(-70.0, 45.0);
  auto [at2, t2] = servoByClick(second);
  ASSERT_EQ(t2.phase, TaskPhase::Succeeded) << t2.message;
  EXPECT_EQ(bootstraps(), 1);
  EXPECT_LT((camera->truthTipPx() - at2).norm(), 1.5)
      << "tip at " << camera->truthTipPx().transpose() << ", clicked " << at2.transpose();
  EXPECT_FALSE(bridge->snapshot()->safety.latched) << bridge->snapshot()->safety.latch_reason;
}

}  // namespace
}  // namespace umanip
