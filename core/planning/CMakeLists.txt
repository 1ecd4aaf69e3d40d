# Planning: pattern formation (3.3): which sphere goes to which target, the order of the pushes, and
# collision-free paths for the probe and the pushed sphere. Plain C++/Eigen, sample plane in um.
umanip_module(umanip_planning
  SOURCES Geometry.cpp Pattern.cpp PushPlanner.cpp
  LIBS umanip_devices_api Eigen3::Eigen)
