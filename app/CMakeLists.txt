# app/: composition root. micromanip-cli (headless) and micromanip (GUI).
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS
             ${PROJECT_SOURCE_DIR}/resources/configs/workstation.sim.json)
file(READ ${PROJECT_SOURCE_DIR}/resources/configs/workstation.sim.json UMANIP_DEFAULT_CONFIG)
configure_file(DefaultConfig.h.in ${PROJECT_BINARY_DIR}/generated/app/DefaultConfig.h @ONLY)

# The headless runner: argument parsing, config loading, experiments. Tests link it too.
umanip_module(umanip_app_cli
  SOURCES cli/Params.cpp cli/Experiment.cpp cli/Experiments.cpp cli/Config.cpp cli/Cli.cpp
          cli/Commands.cpp cli/DetectExperiment.cpp cli/SnapshotCommand.cpp cli/ServoExperiments.cpp
          cli/WorkstationFactory.cpp cli/CheckCommand.cpp cli/AutofocusExperiment.cpp
          cli/OnlineCalibrationExperiment.cpp cli/EmbryoExperiment.cpp
          cli/CalibrationExperiment.cpp cli/PushExperiment.cpp
  LIBS umanip_core umanip_devices_sim umanip_devices_pigcs opencv_imgcodecs)
if(TARGET umanip_devices_aravis)
  target_link_libraries(umanip_app_cli PUBLIC umanip_devices_aravis)
  target_compile_definitions(umanip_app_cli PRIVATE UMANIP_WITH_ARAVIS)
endif()

add_executable(micromanip-cli cli_main.cpp)
target_link_libraries(micromanip-cli PRIVATE umanip_app_cli umanip_warnings)

if(UMANIP_BUILD_GUI)
  add_executable(micromanip gui_main.cpp)
  target_link_libraries(micromanip PRIVATE umanip_ui umanip_app_cli umanip_warnings)
  install(TARGETS micromanip RUNTIME DESTINATION bin)
endif()
install(TARGETS micromanip-cli RUNTIME DESTINATION bin)
