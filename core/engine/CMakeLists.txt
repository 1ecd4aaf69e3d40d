# Engine: the control-loop thread, the task API, the safety supervisor, run logging. It knows no
# particular task and links only the device API, control and perception.
umanip_module(umanip_engine
  SOURCES RunFolder.cpp DeviceHandle.cpp SafetySupervisor.cpp Engine.cpp TaskRunner.cpp
  LIBS umanip_devices_api umanip_control umanip_perception nlohmann_json::nlohmann_json)
