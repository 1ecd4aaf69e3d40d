# Google Benchmark programs, named bench_*; ./dev bench builds them in release and runs them all.
find_package(benchmark REQUIRED)

add_executable(bench_vision bench_vision.cpp)
target_link_libraries(bench_vision PRIVATE umanip_vision umanip_devices_sim benchmark::benchmark
                                           umanip_warnings)
target_include_directories(bench_vision PRIVATE ${PROJECT_SOURCE_DIR})

add_executable(bench_render bench_render.cpp)
target_link_libraries(bench_render PRIVATE umanip_devices_sim benchmark::benchmark umanip_warnings)
target_include_directories(bench_render PRIVATE ${PROJECT_SOURCE_DIR})

add_executable(bench_engine bench_engine.cpp)
target_link_libraries(bench_engine PRIVATE umanip_app_cli benchmark::benchmark umanip_warnings)
target_include_directories(bench_engine PRIVATE ${PROJECT_SOURCE_DIR})

if(TARGET umanip_ui)
  # The window: paint time per view, and the engine's jitter with the window open and closed.
  add_executable(bench_window bench_window.cpp)
  target_link_libraries(bench_window PRIVATE umanip_ui umanip_app_cli benchmark::benchmark
                                             umanip_warnings)
  target_include_directories(bench_window PRIVATE ${PROJECT_SOURCE_DIR})
endif()

# Planning a pattern of 10, 100 and 500 targets: assignment, push order and paths.
add_executable(bench_planning bench_planning.cpp)
target_link_libraries(bench_planning PRIVATE umanip_planning benchmark::benchmark umanip_warnings)
target_include_directories(bench_planning PRIVATE ${PROJECT_SOURCE_DIR})
