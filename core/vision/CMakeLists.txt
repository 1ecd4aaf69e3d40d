# Vision: sphere and end-effector detection (3.1.1), Kalman ROI tracking (3.1.2), focus (3.1.4).
umanip_module(umanip_vision
  SOURCES ImageChecks.cpp Spheres.cpp Probe.cpp ProbeSearch.cpp ProbeSideSearch.cpp Gripper.cpp
          GripperSearch.cpp Tracking.cpp Focus.cpp Autofocus.cpp ContactFlow.cpp Disc.cpp
  LIBS umanip_devices_api opencv_imgproc opencv_video Eigen3::Eigen)
