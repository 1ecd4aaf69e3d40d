// SPDX-License-Identifier: GPL-3.0-or-later
// The stage dock: the live encoder position of every axis of every stage (from the engine's
// snapshot), jog buttons and arrow keys for the selected stage (a step-size selector, Shift for ten
// steps, PgUp/PgDn for z), go-to, a reference move, and a saved-positions list (named, visited,
// stored as JSON in the session's run folder). Every move is an absolute target sent through the
// EngineBridge: the engine's MoveStageCommand, vetted by the safety supervisor (a target outside
// the soft limits is refused there with an event, never clamped here).
#pragma once

#include <functional>
#include <map>
#include <vector>

#include <QSet>
#include <QString>
#include <QVector>
#include <QWidget>

#include "core/engine/Snapshot.h"
#include "devices/api/Workstation.h"
#include "ui/EngineBridge.h"  // Q_DECLARE_METATYPE(SnapshotPtr), before a slot takes one

class QCheckBox;
class QComboBox;
class QDoubleSpinBox;
class QLabel;
class QLineEdit;
class QListWidget;
class QListWidgetItem;
class QStackedWidget;

namespace umanip {

class EngineBridge;

/// What the window knows of a stage's axes: configuration, fixed once the stage is configured.
struct StageAxisInfo {
  QString name;  ///< "x", "y", "z", "theta"
  double min_um = 0.0;
  double max_um = 0.0;
  bool rotary = false;  ///< degrees instead of um
};
struct StageInfo {
  QString name;  ///< the stage's label ("probe", "gripper", "sample")
  QVector<StageAxisInfo> axes;
};
/// The axes of every stage of a workstation. Called once by the composition root before the window
/// opens (the axes are configuration: no device is commanded or read).
QVector<StageInfo> describeStages(const Workstation& workstation);

/// One entry of the saved-positions list.
struct SavedPosition {
  QString name;
  QString stage;
  std::vector<double> position_um;  ///< one value per axis, in the stage's axis order
};

/// GUI thread only.
class StagePanel : public QWidget {
  Q_OBJECT
 public:
  /// positions_file: where the saved positions are kept (JSON, rewritten atomically on every
  /// change); empty: kept for this session only (no run folder). An existing file is loaded.
  StagePanel(QVector<StageInfo> stages, EngineBridge* bridge, QString positions_file,
             QWidget* parent = nullptr);

  /// The jog step for linear axes (um) and rotary axes (deg).
  double stepUm() const;
  double stepDeg() const;
  QString currentStage() const;
  void setCurrentStage(const QString& stage);
  const QVector<SavedPosition>& savedPositions() const { return m_saved; }
  const QString& positionsFile() const { return m_file; }
  /// Why the last load or save of the positions file failed (empty when it did not).
  const QString& fileError() const { return m_fileError; }

  /// Jog the current stage's axis by sign * steps of the selected step.
  void jog(int axis, int sign, int steps = 1);
  /// Move the current stage to the go-to boxes' target.
  void goTo();
  /// Save the current stage's position now under name (a default name when empty).
  void savePosition(const QString& name);
  /// Move to saved position index.
  void visit(int index);
  void removePosition(int index);
  /// Reference move of stage (no question asked).
  void reference(const QString& stage);
  /// Asked before a Reference button's move (the stage; true: go). Default: a dialog.
  void setReferenceConfirmation(std::function<bool(const QString&)> ask) {
    m_confirmReference = std::move(ask);
  }

 public slots:
  void showSnapshot(umanip::SnapshotPtr snapshot);

 signals:
  /// A line for the status bar (a refused jog, where a saved position was written).
  void message(const QString& text);

 private:
  QWidget* buildJogPage(const StageInfo& info, int stage_index);
  void buildShortcuts();
  void moveTo(const QString& stage, const std::vector<double>& target);
  const StageInfo* info(const QString& stage) const;
  void refreshList();
  void storePositions();
  void loadPositions();

  QVector<StageInfo> m_stages;
  EngineBridge* m_bridge;
  QString m_file;
  QString m_fileError;
  SnapshotPtr m_last;
  QComboBox* m_stageBox = nullptr;
  QComboBox* m_step = nullptr;
  QComboBox* m_stepDeg = nullptr;
  QCheckBox* m_keys = nullptr;
  QStackedWidget* m_pages = nullptr;
  /// stage -> its readout labels, go-to boxes (axis order).
  std::map<QString, std::vector<QLabel*>> m_readout;
  std::map<QString, std::vector<QDoubleSpinBox*>> m_goto;
  /// stage -> the target of the operator's last move, the base of the next jog while nothing else
  /// has moved the stage (so quick repeated jogs add up instead of starting from a moving encoder).
  std::map<QString, std::vector<double>> m_target;
  QSet<QString> m_gotoFilled;  ///< stages whose go-to boxes were set from a first reading
  QVector<SavedPosition> m_saved;
  QListWidget* m_list = nullptr;
  QLineEdit* m_name = nullptr;
  bool m_listFromCode = false;
  std::function<bool(const QString&)> m_confirmReference;
};

}  // namespace umanip
