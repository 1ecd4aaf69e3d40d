# Engine: the control-loop thread, tasks, safety supervisor, run logging.
umanip_module(umanip_engine
  SOURCES RunFolder.cpp DeviceHandle.cpp SafetySupervisor.cpp ServoTask.cpp AutofocusTask.cpp
          VirtualPatternTask.cpp CompressTask.cpp PushTask.cpp Engine.cpp
  LIBS umanip_devices_api umanip_control umanip_vision umanip_calibration umanip_estimation
       umanip_planning)
