# Tasks: the state machines the engine runs (servoing, autofocus, virtual-pattern calibration,
# pushing, embryo compression), written against the engine's task API.
umanip_module(umanip_tasks
  SOURCES StationVisit.cpp JacobianBootstrap.cpp ServoTask.cpp AutofocusTask.cpp VirtualPatternTask.cpp GlassPatternTask.cpp
          CompressTask.cpp EmbryoAlign.cpp ContactHeight.cpp ImageStageMap.cpp PushTask.cpp PatternTask.cpp TaskFactory.cpp
  LIBS umanip_engine umanip_perception umanip_vision umanip_calibration umanip_estimation
       umanip_planning umanip_control)
