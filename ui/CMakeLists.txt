# ui/: Qt Widgets only. Talks to the engine through the bridge; no algorithm, no device call.
set(CMAKE_AUTOMOC ON)
umanip_module(umanip_ui
  SOURCES CameraWidget.cpp EngineBridge.cpp ImageConvert.cpp MainWindow.cpp StagePanel.cpp ContrastPanel.cpp LogPanel.cpp
          DevicePanel.cpp
  LIBS Qt6::Widgets QCustomPlotQt6::QCustomPlotQt6 umanip_core)
