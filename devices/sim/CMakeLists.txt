# The simulated workstation (issue 3): physics, optics, sensors and faults behind devices/api.
# Never links core/: it is the independent ground truth that core/ is measured against.
umanip_module(umanip_devices_sim
  SOURCES SimConfig.cpp SimWorld.cpp SimRender.cpp SimDevices.cpp
  LIBS umanip_devices_api opencv_core opencv_imgproc Eigen3::Eigen nlohmann_json::nlohmann_json)
