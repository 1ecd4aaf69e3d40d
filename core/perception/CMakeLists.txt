# Perception: the pipelines the engine runs each tick (the probe tip and the gripper with encoder
# fusion, the sphere map, the side-view tip, and their composition), built from core/vision, and the
# types they share with the engine (features, overlays, the stage history, Jacobians).
umanip_module(umanip_perception
  SOURCES StageHistory.cpp PipelineSupport.cpp EncoderFusion.cpp ProbeTipPipeline.cpp
          SphereMap.cpp GripperPipeline.cpp SideTipPipeline.cpp CompositePerception.cpp
  LIBS umanip_devices_api umanip_vision umanip_control Eigen3::Eigen)
