# app/: the composition root. The Session (session/) builds a workstation's loop from its config;
# the one device factory (workstation/) builds the devices; the experiments (experiments/) score a
# Session on the simulator against its truth; micromanip-cli (cli/) and micromanip (the window)
# open Sessions.
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS
             ${PROJECT_SOURCE_DIR}/resources/configs/workstation.sim.json)
file(READ ${PROJECT_SOURCE_DIR}/resources/configs/workstation.sim.json UMANIP_DEFAULT_CONFIG)
configure_file(DefaultConfig.h.in ${PROJECT_BINARY_DIR}/generated/app/DefaultConfig.h @ONLY)
# The git commit the build was made from (config.json of every record carries it): refreshed at
# every build, rewritten only when it changed.
add_custom_target(umanip_git_commit ALL
  COMMAND ${CMAKE_COMMAND} -DSRC=${PROJECT_SOURCE_DIR}
          -DOUT=${PROJECT_BINARY_DIR}/generated/app/GitCommit.h -P ${CMAKE_CURRENT_SOURCE_DIR}/GitCommit.cmake
  BYPRODUCTS ${PROJECT_BINARY_DIR}/generated/app/GitCommit.h
  COMMENT "git commit for the session record" VERBATIM)

# The Session and what the window and the CLI share (config, parameters, exit codes). It links the
# product's core and the device API only: never the simulator or a device backend (the truth
# firewall; tests/unit/layering checks the includes too).
umanip_module(umanip_session
  SOURCES session/Config.cpp session/Params.cpp session/ExitCodes.cpp session/Session.cpp
          session/SessionTasks.cpp session/SessionCalibration.cpp session/SessionPerception.cpp session/CalibrationKeeper.cpp
          session/OnlineRecalibration.cpp
  LIBS umanip_core umanip_devices_api nlohmann_json::nlohmann_json)
add_dependencies(umanip_session umanip_git_commit)
# The system config folder the programs read without --config: <this>/micromanip, where the
# package installs its conffiles (installer/CMakeLists.txt), whatever the build's install prefix.
set(UMANIP_SYSCONFDIR "/etc" CACHE PATH "Folder whose micromanip/ holds the system's config")
set_property(SOURCE session/Config.cpp APPEND PROPERTY COMPILE_DEFINITIONS
             UMANIP_SYSCONFDIR="${UMANIP_SYSCONFDIR}")

# The one device factory: "sim" or "lab" (PI stages, Aravis cameras).
umanip_module(umanip_workstation
  SOURCES workstation/WorkstationFactory.cpp workstation/ConfigCheck.cpp
  LIBS umanip_devices_api umanip_devices_sim umanip_devices_pigcs umanip_session)
if(TARGET umanip_devices_aravis)
  target_link_libraries(umanip_workstation PUBLIC umanip_devices_aravis)
  target_compile_definitions(umanip_workstation PUBLIC UMANIP_WITH_ARAVIS)
endif()
if(TARGET umanip_devices_comedi)
  target_link_libraries(umanip_workstation PUBLIC umanip_devices_comedi)
  target_compile_definitions(umanip_workstation PUBLIC UMANIP_WITH_COMEDI)
endif()

# The chapter-5 experiments: each opens a Session on the simulated workstation and scores it
# against the simulator's truth (the only product code that may read it).
umanip_module(umanip_experiments
  SOURCES experiments/Experiment.cpp experiments/Experiments.cpp experiments/SimBench.cpp
          experiments/DetectExperiment.cpp experiments/ServoExperiments.cpp
          experiments/IdentifyExperiment.cpp
          experiments/AutofocusExperiment.cpp experiments/OnlineCalibrationExperiment.cpp
          experiments/EmbryoExperiment.cpp experiments/CalibrationExperiment.cpp
          experiments/PushExperiment.cpp experiments/PatternExperiment.cpp
  LIBS umanip_session umanip_workstation umanip_devices_sim umanip_core opencv_imgcodecs)

# The headless front end: argument parsing and the sub-commands. Tests link it too.
umanip_module(umanip_app_cli
  SOURCES cli/Cli.cpp cli/Commands.cpp cli/CheckCommand.cpp cli/SnapshotCommand.cpp
          cli/CalibrationsCommand.cpp cli/DevicesCommand.cpp cli/GrabCommand.cpp
          cli/ConfigCommand.cpp cli/Sweep.cpp
  LIBS umanip_experiments umanip_session umanip_workstation umanip_devices_sim opencv_imgcodecs)

add_executable(micromanip-cli cli_main.cpp)
target_link_libraries(micromanip-cli PRIVATE umanip_app_cli umanip_warnings)

if(UMANIP_BUILD_GUI)
  # The window links the session, the factory and the UI: not the experiments.
  add_executable(micromanip gui_main.cpp)
  target_link_libraries(micromanip PRIVATE umanip_ui umanip_session umanip_workstation
                                           umanip_warnings)
  install(TARGETS micromanip RUNTIME DESTINATION bin)
endif()
install(TARGETS micromanip-cli RUNTIME DESTINATION bin)
