// SPDX-License-Identifier: GPL-3.0-or-later
// The window's shell: the menu bar (File, View, Tools, Help), the layout remembered in QSettings,
// and the question before closing during a task. Kept apart from MainWindow.cpp (the views, the
// toolbar and the panels' wiring).
#include <QAction>
#include <QApplication>
#include <QCloseEvent>
#include <QDesktopServices>
#include <QDialog>
#include <QDir>
#include <QDockWidget>
#include <QFile>
#include <QFileDialog>
#include <QFileInfo>
#include <QMenu>
#include <QMenuBar>
#include <QMessageBox>
#include <QProcess>
#include <QStatusBar>
#include <QTextBrowser>
#include <QToolBar>
#include <QUrl>
#include <QVBoxLayout>

#include "ui/EngineBridge.h"
#include "ui/MainWindow.h"
#include "ui/WindowSettings.h"

namespace umanip {

MainWindow::~MainWindow() = default;

void MainWindow::buildShell(const SessionInfo& session) {
  m_settings = std::make_unique<WindowSettings>(session.settings_file);
  if (!session.config_file.isEmpty()) {
    m_settings->addRecentConfig(session.config_file);
  }

  QMenu* file = menuBar()->addMenu(tr("&File"));
  QAction* open = file->addAction(tr("&Open config..."));
  open->setObjectName(QStringLiteral("open_config"));
  open->setShortcut(QKeySequence::Open);
  open->setToolTip(
      tr("Open another workstation config: this session closes and a new window "
         "starts on it"));
  connect(open, &QAction::triggered, this, [this] {
    const QString path = QFileDialog::getOpenFileName(this, tr("Open a workstation config"),
                                                      QString(), tr("Configs (*.json)"));
    if (!path.isEmpty()) {
      openConfig(path);
    }
  });
  QMenu* recent = file->addMenu(tr("Recent configs"));
  recent->setObjectName(QStringLiteral("recent_configs"));
  connect(recent, &QMenu::aboutToShow, this, [this, recent] {
    recent->clear();
    const QStringList list = m_settings->recentConfigs();
    if (list.isEmpty()) {
      recent->addAction(tr("(none yet)"))->setEnabled(false);
    }
    for (const QString& p : list) {
      connect(recent->addAction(p), &QAction::triggered, this, [this, p] { openConfig(p); });
    }
  });
  QAction* folder = file->addAction(tr("Open &run folder"));
  folder->setObjectName(QStringLiteral("menu_run_folder"));
  folder->setEnabled(!m_recordDir.isEmpty());
  folder->setToolTip(m_recordDir.isEmpty() ? tr("This session is not recorded")
                                           : tr("Open this session's record: %1").arg(m_recordDir));
  connect(folder, &QAction::triggered, this,
          [this] { QDesktopServices::openUrl(QUrl::fromLocalFile(m_recordDir)); });
  file->addSeparator();
  QAction* quit = file->addAction(tr("&Quit"));
  quit->setShortcut(QKeySequence::Quit);
  connect(quit, &QAction::triggered, this, &QWidget::close);

  // View: every dock and toolbar, by its own toggle action.
  QMenu* view = menuBar()->addMenu(tr("&View"));
  view->setObjectName(QStringLiteral("view_menu"));
  for (QDockWidget* d : findChildren<QDockWidget*>()) {
    view->addAction(d->toggleViewAction());
  }
  view->addSeparator();
  for (QToolBar* t : findChildren<QToolBar*>()) {
    view->addAction(t->toggleViewAction());
  }

  // Tools: the toolbar's tasks, with shortcuts.
  QMenu* tools = menuBar()->addMenu(tr("&Tools"));
  const std::pair<const char*, const char*> kTools[] = {
      {"autofocus", "Ctrl+F"}, {"calibrate", "Ctrl+K"},   {"find_tip", "Ctrl+T"},
      {"run_trajectory", ""},  {"cancel_task", "Ctrl+."}, {"reset_safety", ""},
      {"record", "Ctrl+R"},    {"export_plots", ""}};
  for (const auto& [name, keys] : kTools) {
    if (QAction* a = findChild<QAction*>(QLatin1String(name))) {
      if (*keys) {
        a->setShortcut(QKeySequence(QLatin1String(keys)));
      }
      tools->addAction(a);
    }
  }

  QMenu* help = menuBar()->addMenu(tr("&Help"));
  QAction* readme = help->addAction(tr("&README"));
  readme->setObjectName(QStringLiteral("help_readme"));
  readme->setShortcut(QKeySequence::HelpContents);
  connect(readme, &QAction::triggered, this, &MainWindow::showReadme);
  QAction* about = help->addAction(tr("&About MicroManip"));
  connect(about, &QAction::triggered, this, [this] {
    QMessageBox::about(
        this, tr("About MicroManip"),
        tr("<b>MicroManip %1</b><p>Operator program of a micromanipulation workstation under a "
           "microscope: visual servoing, calibration, pushing and compression (after an MS "
           "thesis, 2008).</p><p>GPL-3.0-or-later.</p>")
            .arg(QCoreApplication::applicationVersion()));
  });
}

void MainWindow::openConfig(const QString& path) {
  m_settings->addRecentConfig(path);
  // One session per window: a new program on the config, then this one closes (asking first when
  // a task runs).
  if (!close()) {
    return;
  }
  if (!QProcess::startDetached(QCoreApplication::applicationFilePath(),
                               {QStringLiteral("--config"), path})) {
    QMessageBox::critical(nullptr, tr("MicroManip"), tr("cannot start a window on %1").arg(path));
  }
}

void MainWindow::showReadme() {
  // Installed beside the program, or the source tree's for a build that is not installed.
  const QString app = QCoreApplication::applicationDirPath();
  const QStringList candidates = {
      app + QStringLiteral("/../share/doc/micromanip/README.md"),
#ifdef UMANIP_SOURCE_README
      QStringLiteral(UMANIP_SOURCE_README),
#endif
  };
  for (const QString& c : candidates) {
    QFile f(c);
    if (!f.open(QIODevice::ReadOnly)) {
      continue;
    }
    auto* dlg = new QDialog(this);
    dlg->setAttribute(Qt::WA_DeleteOnClose);
    dlg->setWindowTitle(tr("MicroManip README"));
    auto* lay = new QVBoxLayout(dlg);
    auto* text = new QTextBrowser(dlg);
    text->setSearchPaths({QFileInfo(c).absolutePath()});
    text->setOpenExternalLinks(true);
    text->setMarkdown(QString::fromUtf8(f.readAll()));
    lay->addWidget(text);
    dlg->resize(900, 700);
    dlg->show();
    return;
  }
  statusBar()->showMessage(tr("README not found (looked in %1)").arg(candidates.join(", ")), 8000);
}

void MainWindow::showEvent(QShowEvent* event) {
  QMainWindow::showEvent(event);
  if (!m_layoutRestored) {  // once every dock exists, whoever added it
    m_layoutRestored = true;
    m_settings->restoreLayout(*this);
  }
}

void MainWindow::closeEvent(QCloseEvent* event) {
  SnapshotPtr s = m_bridge ? m_bridge->snapshot() : nullptr;
  if (s && s->task.phase == TaskPhase::Running) {
    const QString question = tr("The task '%1' is running. Cancel it and close the window?")
                                 .arg(QString::fromStdString(s->task.name));
    auto ask = m_confirmClose ? m_confirmClose : [this](const QString& q) {
      return QMessageBox::question(this, tr("Close MicroManip"), q,
                                   QMessageBox::Yes | QMessageBox::No,
                                   QMessageBox::No) == QMessageBox::Yes;
    };
    if (!ask(question)) {
      event->ignore();
      return;
    }
    m_bridge->cancelTask();
  }
  m_settings->saveLayout(*this);
  event->accept();
}

}  // namespace umanip
