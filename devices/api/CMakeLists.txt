# Device interfaces and data types: everything above is written against these.
umanip_module(umanip_devices_api
  SOURCES Status.cpp Clock.cpp Checks.cpp Device.cpp Camera.cpp Stage.cpp Devices.cpp Workstation.cpp
          ConfigFields.cpp
  LIBS opencv_core nlohmann_json::nlohmann_json Threads::Threads)
