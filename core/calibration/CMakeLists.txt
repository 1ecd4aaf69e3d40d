# Calibration: the weak-perspective microscope model and its RAC solver (4.2), pattern features
# (4.2.1), the virtual pattern (4.2.2), the store of accepted calibrations; the online RLS form
# (4.3) lives in core/estimation.
umanip_module(umanip_calibration
  SOURCES Rotation.cpp WeakPerspective.cpp PatternFeatures.cpp CalibrationStore.cpp
  LIBS umanip_devices_api Eigen3::Eigen nlohmann_json::nlohmann_json opencv_imgproc)
