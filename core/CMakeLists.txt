# core/: the product's brain, plain C++20 + Eigen + OpenCV, no Qt. One static library per module;
# umanip_core is all of them.
add_subdirectory(calibration)
add_subdirectory(control)
add_subdirectory(perception)
add_subdirectory(engine)
add_subdirectory(estimation)
add_subdirectory(planning)
add_subdirectory(tasks)
add_subdirectory(vision)

add_library(umanip_core INTERFACE)
target_link_libraries(umanip_core INTERFACE umanip_calibration umanip_control umanip_engine umanip_perception umanip_tasks
                                                umanip_estimation umanip_planning umanip_vision)
