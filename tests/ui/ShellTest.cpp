// SPDX-License-Identifier: GPL-3.0-or-later
// The window's shell: the docks' layout survives a restart (QSettings in a temporary file), closing
// while a task runs asks first (and cancels the task when told to close), the menus hold what they
// promise, and every control says what it does in a tooltip.
#include <QAbstractButton>
#include <QAbstractItemView>
#include <QAbstractSpinBox>
#include <QCheckBox>
#include <QComboBox>
#include <QDockWidget>
#include <QFile>
#include <QLineEdit>
#include <QMenu>
#include <QMenuBar>
#include <QToolButton>

#include "tests/ui/WindowBench.h"
#include "ui/WindowSettings.h"

namespace umanip {
namespace {

using ShellTest = WindowBench;

QDockWidget* dock(MainWindow& w, const char* name) {
  return w.findChild<QDockWidget*>(QLatin1String(name));
}

TEST_F(ShellTest, TheLayoutSurvivesARestart) {
  QDockWidget* stages = dock(*window, "stage_dock");
  QDockWidget* log = dock(*window, "log_dock");
  ASSERT_TRUE(stages && log);
  EXPECT_EQ(window->dockWidgetArea(stages), Qt::LeftDockWidgetArea);
  // The operator moves the stages to the right and closes the log, then quits.
  window->addDockWidget(Qt::RightDockWidgetArea, stages);
  log->close();
  window->resize(1300, 860);
  QApplication::processEvents();
  const QSize size = window->size();  // as far as the docks' minimum sizes allow
  ASSERT_TRUE(window->close());
  ASSERT_TRUE(QFile::exists(dir.filePath(QStringLiteral("settings.ini"))));

  openWindow();  // a new window on the same settings file
  stages = dock(*window, "stage_dock");
  log = dock(*window, "log_dock");
  ASSERT_TRUE(stages && log);
  EXPECT_EQ(window->dockWidgetArea(stages), Qt::RightDockWidgetArea);
  EXPECT_FALSE(log->isVisible());
  EXPECT_TRUE(dock(*window, "device_dock")->isVisible());
  EXPECT_EQ(window->size(), size);
}

TEST_F(ShellTest, ClosingDuringATaskAsksFirst) {
  QStringList asked;
  bool answer = false;
  window->setCloseConfirmation([&](const QString& q) {
    asked << q;
    return answer;
  });
  // No task: no question.
  ASSERT_TRUE(window->close());
  EXPECT_TRUE(asked.isEmpty());
  openWindow();
  window->setCloseConfirmation([&](const QString& q) {
    asked << q;
    return answer;
  });
  // A trajectory runs: the window asks, and stays open on No.
  bridge->startTrajectory(QStringLiteral("circle"), 20.0, 8.0, 8.0);
  step(2);
  ASSERT_EQ(bridge->snapshot()->task.phase, TaskPhase::Running) << bridge->snapshot()->task.message;
  EXPECT_FALSE(window->close());
  ASSERT_EQ(asked.size(), 1);
  EXPECT_TRUE(asked[0].contains(QStringLiteral("trajectory"))) << asked[0].toStdString();
  EXPECT_TRUE(window->isVisible());
  step(2);
  EXPECT_EQ(bridge->snapshot()->task.phase, TaskPhase::Running);
  // Yes: the task is cancelled and the window closes.
  answer = true;
  EXPECT_TRUE(window->close());
  EXPECT_EQ(asked.size(), 2);
  step(3);
  EXPECT_NE(bridge->snapshot()->task.phase, TaskPhase::Running);
}

TEST_F(ShellTest, TheMenusHoldFileViewToolsHelp) {
  QStringList menus;
  for (QAction* a : window->menuBar()->actions()) {
    menus << a->text().remove(QLatin1Char('&'));
  }
  EXPECT_EQ(menus, (QStringList{QStringLiteral("File"), QStringLiteral("View"),
                                QStringLiteral("Tools"), QStringLiteral("Help")}));
  for (const char* name : {"open_config", "menu_run_folder", "help_readme"}) {
    EXPECT_NE(window->findChild<QAction*>(QLatin1String(name)), nullptr) << name;
  }
  EXPECT_TRUE(window->findChild<QAction*>(QStringLiteral("menu_run_folder"))->isEnabled());
  auto* view = window->findChild<QMenu*>(QStringLiteral("view_menu"));
  ASSERT_NE(view, nullptr);
  for (QDockWidget* d : window->findChildren<QDockWidget*>()) {
    EXPECT_TRUE(view->actions().contains(d->toggleViewAction())) << d->objectName().toStdString();
  }
  // The session's config goes first in the recent configs.
  const QString cfg = dir.filePath(QStringLiteral("my.json"));
  QFile f(cfg);
  ASSERT_TRUE(f.open(QIODevice::WriteOnly));
  f.write("{}");
  f.close();
  config_file = cfg;
  openWindow();
  EXPECT_EQ(window->settings().recentConfigs().value(0), cfg);
}

TEST_F(ShellTest, EveryControlHasATooltip) {
  QStringList missing;
  for (QWidget* w : window->findChildren<QWidget*>()) {
    // Parts of a composite control (a spin box's editor, a dock's title buttons, a combo's view)
    // are covered by their owner.
    QWidget* p = w->parentWidget();
    const bool part = qobject_cast<QAbstractSpinBox*>(p) || qobject_cast<QComboBox*>(p) ||
                      qobject_cast<QAbstractItemView*>(p) || qobject_cast<QLineEdit*>(p) ||
                      qobject_cast<QDockWidget*>(p) || w->inherits("QTabBar") ||
                      (p && p->inherits("QTabBar")) || w->objectName().startsWith("qt_");
    const bool control = qobject_cast<QAbstractButton*>(w) || qobject_cast<QComboBox*>(w) ||
                         qobject_cast<QAbstractSpinBox*>(w) || qobject_cast<QLineEdit*>(w);
    if (!control || part) {
      continue;
    }
    QString tip = w->toolTip();
    if (auto* tb = qobject_cast<QToolButton*>(w); tb && tb->defaultAction()) {
      // A toolbar button shows its action's tooltip, which must say more than its name.
      tip = tb->defaultAction()->toolTip() == tb->defaultAction()->text().remove('&')
                ? QString()
                : tb->defaultAction()->toolTip();
    }
    if (tip.isEmpty()) {
      missing << QStringLiteral("%1 '%2' (%3)")
                     .arg(QString::fromLatin1(w->metaObject()->className()), w->objectName(),
                          qobject_cast<QAbstractButton*>(w)
                              ? qobject_cast<QAbstractButton*>(w)->text()
                              : QString());
    }
  }
  EXPECT_TRUE(missing.isEmpty()) << missing.join(QStringLiteral("\n")).toStdString();
}

}  // namespace
}  // namespace umanip
