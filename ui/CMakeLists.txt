# ui/: Qt Widgets only. Talks to the engine through the bridge; no algorithm, no device call.
set(CMAKE_AUTOMOC ON)
# Snaps: TIFF with 16 bits and ImageJ metadata (libtiff-dev).
find_package(TIFF REQUIRED)
umanip_module(umanip_ui
  SOURCES CameraWidget.cpp CompressionPanel.cpp EngineBridge.cpp ImageConvert.cpp MainWindow.cpp
          StagePanel.cpp ContrastPanel.cpp LogPanel.cpp DevicePanel.cpp MainWindowShell.cpp
          WindowSettings.cpp Snap.cpp CalibrationWizard.cpp CameraPanel.cpp VideoRecorder.cpp
          PlotPanel.cpp MainWindowMedia.cpp PatternPanel.cpp
  LIBS Qt6::Widgets QCustomPlotQt6::QCustomPlotQt6 TIFF::TIFF umanip_core opencv_videoio opencv_imgproc)
# Help > README of a build that is not installed.
target_compile_definitions(umanip_ui PRIVATE UMANIP_SOURCE_README="${PROJECT_SOURCE_DIR}/README.md")
# The window's icon (the desktop entry's too), compiled in: setWindowIcon(":/icons/...svg").
qt_add_resources(umanip_ui "umanip_icons" PREFIX "/" BASE "${PROJECT_SOURCE_DIR}/resources"
  FILES "${PROJECT_SOURCE_DIR}/resources/icons/org.micromanip.MicroManip.svg")
