# Control: interaction matrix (App. A), proportional and optimal IBVS (3.1.3), our predictive law,
# trajectories (5.1.1).
umanip_module(umanip_control
  SOURCES InteractionMatrix.cpp ServoLaw.cpp Trajectory.cpp
  LIBS umanip_devices_api Eigen3::Eigen)
