# tests/: GoogleTest, one folder per layer, plus end-to-end (sim), GUI (ui) and benchmarks (bench).
# Labels: unit, sim, aravis, ui; hw (real devices) and slow (sweeps, long runs), which ./dev test leaves out.
find_package(GTest REQUIRED)
include(GoogleTest)

# umanip_add_gtest(NAME SOURCES ... LIBS ... LABELS ... [OWN_MAIN] [RESOURCE_LOCK name]): one test
# program; each TEST is one ctest test carrying the labels. OWN_MAIN: the sources bring main()
# (widget tests need a QApplication first). RESOURCE_LOCK: ctest runs no two tests holding the same
# lock at once (a machine-wide resource such as a fixed port).
function(umanip_add_gtest name)
  cmake_parse_arguments(T "OWN_MAIN" "RESOURCE_LOCK" "SOURCES;LIBS;LABELS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  if(NOT T_OWN_MAIN)
    target_link_libraries(${name} PRIVATE GTest::gtest_main)
  endif()
  target_link_libraries(${name} PRIVATE ${T_LIBS} GTest::gtest umanip_warnings)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR})
  set(extra)
  if(T_RESOURCE_LOCK)
    set(extra RESOURCE_LOCK "${T_RESOURCE_LOCK}")
  endif()
  gtest_discover_tests(${name} DISCOVERY_MODE PRE_TEST
                       PROPERTIES LABELS "${T_LABELS}" ENVIRONMENT "QT_QPA_PLATFORM=offscreen"
                                  ${extra})
endfunction()

# DESIGN.md's layers and the truth firewall, checked on the sources.
umanip_add_gtest(test_layering
  SOURCES unit/layering/LayeringTest.cpp
  LIBS LABELS unit)
target_compile_definitions(test_layering PRIVATE UMANIP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

umanip_add_gtest(test_devices_api
  SOURCES unit/devices/StatusTest.cpp unit/devices/ClockTest.cpp
          unit/devices/DeviceLifecycleTest.cpp unit/devices/StageChecksTest.cpp
  LIBS umanip_devices_api LABELS unit)

umanip_add_gtest(test_app_cli
  SOURCES unit/app/ParamsTest.cpp unit/app/CliTest.cpp unit/engine/RunFolderTest.cpp
          unit/app/ConfigCheckTest.cpp unit/app/HardwareCommandsTest.cpp
  LIBS umanip_app_cli LABELS unit)

umanip_add_gtest(test_control
  SOURCES unit/control/InteractionMatrixTest.cpp unit/control/ServoLawTest.cpp
  LIBS umanip_control LABELS unit)

umanip_add_gtest(test_calibration
  SOURCES unit/calibration/RotationTest.cpp unit/calibration/WeakPerspectiveTest.cpp
          unit/calibration/CalibrationStoreTest.cpp unit/calibration/CalibrationInputTest.cpp
  LIBS umanip_calibration LABELS unit)

umanip_add_gtest(test_calibration_sim
  SOURCES sim/calibration/WeakPerspectiveSimTest.cpp
  LIBS umanip_calibration umanip_devices_sim LABELS sim)

umanip_add_gtest(test_estimation
  SOURCES unit/estimation/RlsTest.cpp unit/estimation/OnlineCalibrationTest.cpp
          unit/estimation/ZoomScaleTest.cpp
  LIBS umanip_estimation LABELS unit)

umanip_add_gtest(test_membrane
  SOURCES unit/estimation/MembraneModelTest.cpp unit/estimation/MembraneVariantsTest.cpp
  LIBS umanip_estimation LABELS unit)

umanip_add_gtest(test_planning
  SOURCES unit/planning/PatternTest.cpp unit/planning/PushPlannerTest.cpp
  LIBS umanip_planning LABELS unit)

umanip_add_gtest(test_embryo_sim
  SOURCES sim/estimation/EmbryoSimTest.cpp
  LIBS umanip_app_cli LABELS sim)
target_compile_definitions(test_embryo_sim PRIVATE UMANIP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# Every camera renders at full size with a 1.4 mm embryo in view: ~2 min a case on 2 cores.
umanip_add_gtest(test_embryo_align_sim
  SOURCES sim/estimation/EmbryoAlignSimTest.cpp
  LIBS umanip_app_cli LABELS slow)

umanip_add_gtest(test_vision
  SOURCES unit/vision/SpheresTest.cpp unit/vision/ProbeTest.cpp unit/vision/FocusTest.cpp
          unit/vision/TrackingTest.cpp unit/vision/BadInputTest.cpp unit/vision/GripperTest.cpp
          unit/vision/ContactFlowTest.cpp
  LIBS umanip_vision LABELS unit)

umanip_add_gtest(test_perception
  SOURCES unit/perception/ProbeSearchTest.cpp unit/perception/ProbeTipPipelineTest.cpp
          unit/perception/SphereMapTest.cpp unit/perception/GripperPipelineTest.cpp
          unit/perception/SideTipPipelineTest.cpp unit/perception/CompositePerceptionTest.cpp
          unit/perception/EncoderFusionTest.cpp unit/perception/StageHistoryTest.cpp
  LIBS umanip_perception LABELS unit)

umanip_add_gtest(test_perception_sim
  SOURCES sim/perception/PerceptionSimTest.cpp
  LIBS umanip_perception umanip_devices_sim LABELS sim)

umanip_add_gtest(test_session_perception_sim
  SOURCES sim/perception/SessionPerceptionSimTest.cpp
  LIBS umanip_app_cli LABELS sim)

umanip_add_gtest(test_autofocus
  SOURCES unit/vision/AutofocusTest.cpp
  LIBS umanip_vision LABELS unit)

umanip_add_gtest(test_sim_autofocus
  SOURCES sim/vision/AutofocusSimTest.cpp
  LIBS umanip_app_cli LABELS sim)

umanip_add_gtest(test_sim_vision
  SOURCES sim/vision/VisionSimTest.cpp sim/vision/ProbeSideSimTest.cpp
          sim/vision/ProbeGripperSimTest.cpp
          sim/vision/SphereShippedPlantSimTest.cpp
  LIBS umanip_vision umanip_devices_sim LABELS sim)

# Small spheres on the default plant: found above the detector's floor, refused below it.
umanip_add_gtest(test_sim_sphere_floor
  SOURCES sim/vision/SphereFloorSimTest.cpp
  LIBS umanip_app_cli LABELS sim)
umanip_add_gtest(test_sim_disc
  SOURCES sim/vision/DiscSimTest.cpp
  LIBS umanip_vision umanip_devices_sim LABELS sim)
target_compile_definitions(test_sim_disc PRIVATE UMANIP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

umanip_add_gtest(test_engine
  SOURCES unit/engine/EngineTest.cpp unit/engine/TaskApiTest.cpp unit/engine/StillFeatureWaitTest.cpp
          unit/engine/BootstrapFitTest.cpp
  LIBS umanip_engine umanip_tasks opencv_core LABELS unit)

umanip_add_gtest(test_sim_engine
  SOURCES sim/engine/ServoSimTest.cpp sim/engine/VirtualPatternSimTest.cpp sim/engine/LatencySimTest.cpp
          sim/calibration/CalibrateExperimentSimTest.cpp sim/engine/CrowdedServoSimTest.cpp
  LIBS umanip_app_cli LABELS sim)

# Every camera and tool of the calibrate experiment (issue 14), end to end.
umanip_add_gtest(test_calibrate_tools_sim
  SOURCES sim/calibration/CalibrateToolsSimTest.cpp sim/calibration/GlassTaskSimTest.cpp
  LIBS umanip_app_cli LABELS sim)
umanip_add_gtest(test_calibrate_tools_sweep
  SOURCES sim/calibration/CalibrateToolsSimTest.cpp
  LIBS umanip_app_cli LABELS slow)
target_compile_definitions(test_calibrate_tools_sweep PRIVATE UMANIP_CALIBRATE_SWEEP=1)

# The sweep through the real process runner: two runs of a short experiment as child processes.
add_test(NAME micromanip-cli.SweepRunsChildProcesses
         COMMAND $<TARGET_FILE:micromanip-cli> sweep detect --seeds 2 --set frames=1 --json)
set_tests_properties(micromanip-cli.SweepRunsChildProcesses PROPERTIES LABELS sim
                     PASS_REGULAR_EXPRESSION "\"runs\": 2")

umanip_add_gtest(test_session_sim
  SOURCES sim/session/SessionSimTest.cpp
  LIBS umanip_experiments LABELS sim)

umanip_add_gtest(test_push_sim
  SOURCES sim/engine/PushSimTest.cpp
  LIBS umanip_app_cli LABELS sim)

umanip_add_gtest(test_push_pattern_sim
  SOURCES sim/engine/PatternExperimentSimTest.cpp
  LIBS umanip_app_cli LABELS sim)
umanip_add_gtest(test_push_pattern_slow
  SOURCES sim/engine/PatternExperimentSimTest.cpp
  LIBS umanip_app_cli LABELS slow)
target_compile_definitions(test_push_pattern_slow PRIVATE UMANIP_PATTERN_SLOW=1)

umanip_add_gtest(test_pattern_sim
  SOURCES sim/calibration/PatternSimTest.cpp
  LIBS umanip_calibration umanip_devices_sim opencv_imgproc LABELS sim)

umanip_add_gtest(test_online_calibration_sim
  SOURCES sim/calibration/OnlineCalibrationSimTest.cpp sim/calibration/OnlineRecalibrationSimTest.cpp
  LIBS umanip_app_cli LABELS sim)

umanip_add_gtest(test_sim
  SOURCES unit/sim/SimOpticsTest.cpp unit/sim/SimPhysicsTest.cpp unit/sim/SimDevicesTest.cpp
          unit/sim/SimMechanicsTest.cpp unit/sim/SimBenchOpticsTest.cpp
  LIBS umanip_devices_sim LABELS sim)
target_compile_definitions(test_sim PRIVATE UMANIP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

umanip_add_gtest(test_pigcs
  SOURCES pigcs/PiStageTest.cpp pigcs/GcsTransportTest.cpp pigcs/GcsProbeTest.cpp
  LIBS umanip_devices_pigcs LABELS unit)

# The PI driver under injected controller errors, silence and disconnects, alone and in the engine.
umanip_add_gtest(test_pigcs_faults
  SOURCES pigcs/PiStageFaultTest.cpp
  LIBS umanip_devices_pigcs umanip_engine opencv_core LABELS unit)

if(TARGET umanip_devices_comedi)
  # The Comedi force-sensor backend through its seam (a fake board).
  umanip_add_gtest(test_comedi
    SOURCES unit/devices/ComediForceSensorTest.cpp
    LIBS umanip_devices_comedi LABELS unit)
endif()

if(TARGET umanip_devices_aravis)
  umanip_add_gtest(test_aravis
    SOURCES aravis/AravisCameraTest.cpp
    LIBS umanip_devices_aravis LABELS aravis)
  umanip_add_gtest(test_lab
    SOURCES aravis/LabWorkstationTest.cpp
    LIBS umanip_app_cli LABELS aravis)
  # The GigE Vision simulator on loopback, packet loss, a stopped camera, grab and discovery; the
  # program runs in a network namespace of its own (its main()).
  umanip_add_gtest(test_aravis_gige OWN_MAIN
    SOURCES aravis/netns_main.cpp aravis/GvCameraTest.cpp
    LIBS umanip_app_cli PkgConfig::ARAVIS opencv_imgcodecs LABELS aravis)
  # The same with Debian's own simulator program (aravis-tools), through micromanip-cli grab.
  find_program(UMANIP_ARV_FAKE_GV_CAMERA arv-fake-gv-camera-0.8)
  if(UMANIP_ARV_FAKE_GV_CAMERA)
    add_test(NAME micromanip-cli.GrabFromDebiansGigESimulatorWithPacketLoss
             COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/aravis/fake_gv_binary_test.sh
                     $<TARGET_FILE:micromanip-cli> ${UMANIP_ARV_FAKE_GV_CAMERA}
                     ${CMAKE_CURRENT_BINARY_DIR}/fake-gv-grab)
    set_tests_properties(micromanip-cli.GrabFromDebiansGigESimulatorWithPacketLoss
                         PROPERTIES LABELS aravis SKIP_RETURN_CODE 77 TIMEOUT 120)
  endif()
  if(UMANIP_BUILD_GUI)
    # The window on a lab workstation, closed loop: a GigE Vision fake camera (one per machine: it
    # binds UDP 3956) renders the probe where the GCS peer's stage is.
    umanip_add_gtest(test_lab_window OWN_MAIN RESOURCE_LOCK gige_fake_camera
      SOURCES ui/main.cpp aravis/LabWindowTest.cpp
      LIBS umanip_ui umanip_session umanip_workstation Qt6::Test PkgConfig::ARAVIS
      LABELS aravis)
  endif()
endif()

if(UMANIP_BUILD_GUI)
  # The window's front door: --help answers without a display, and the window renders the
  # simulated workstation (the probe found by its image, a trajectory run) to a screenshot.
  add_test(NAME micromanip.HelpWithoutADisplay
           COMMAND ${CMAKE_COMMAND} -E env --unset=DISPLAY --unset=WAYLAND_DISPLAY
                   --unset=QT_QPA_PLATFORM $<TARGET_FILE:micromanip> --help)
  set_tests_properties(micromanip.HelpWithoutADisplay PROPERTIES LABELS ui
                       PASS_REGULAR_EXPRESSION "Usage:.*--config")
  add_test(NAME micromanip.ScreenshotOfTheSimulatedWorkstation
           COMMAND ${CMAKE_COMMAND} -E env QT_QPA_PLATFORM=offscreen
                   XDG_DATA_HOME=${CMAKE_CURRENT_BINARY_DIR}/screenshot-xdg
                   sh -c "rm -f shot.png && '$<TARGET_FILE:micromanip>' --set trajectory=circle \
                          --screenshot shot.png --quit-after 6000 && test -s shot.png && \
                          ls '${CMAKE_CURRENT_BINARY_DIR}/screenshot-xdg/micromanip/runs'/*/config.json"
           WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
  set_tests_properties(micromanip.ScreenshotOfTheSimulatedWorkstation PROPERTIES LABELS ui)

  umanip_add_gtest(test_ui OWN_MAIN
    SOURCES ui/main.cpp ui/MainWindowTest.cpp ui/CompressionPanelTest.cpp ui/StageDockTest.cpp
            ui/ImageConvertTest.cpp ui/LogDeviceTest.cpp ui/ShellTest.cpp ui/SnapTest.cpp
            ui/CameraControlsTest.cpp ui/ViewZoomTest.cpp ui/MediaTest.cpp
            ui/PatternPanelTest.cpp
    LIBS umanip_ui umanip_app_cli Qt6::Test LABELS ui)
  target_compile_definitions(test_ui PRIVATE UMANIP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  umanip_add_gtest(test_ui_compress_vision OWN_MAIN
    SOURCES ui/main.cpp ui/CompressionVisionTest.cpp
    LIBS umanip_ui umanip_app_cli Qt6::Test LABELS slow)
  target_compile_definitions(test_ui_compress_vision PRIVATE UMANIP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

  umanip_add_gtest(test_calibration_wizard OWN_MAIN
    SOURCES ui/main.cpp ui/CalibrationWizardTest.cpp
    LIBS umanip_ui umanip_app_cli Qt6::Test LABELS ui)
endif()

# The package's desktop entry and AppStream metainfo, validated as distributions do.
find_program(UMANIP_DESKTOP_VALIDATE desktop-file-validate)
if(UMANIP_DESKTOP_VALIDATE)
  add_test(NAME installer.DesktopEntryIsValid
           COMMAND ${UMANIP_DESKTOP_VALIDATE}
                   ${PROJECT_SOURCE_DIR}/installer/org.micromanip.MicroManip.desktop)
  set_tests_properties(installer.DesktopEntryIsValid PROPERTIES LABELS unit)
endif()
find_program(UMANIP_APPSTREAMCLI appstreamcli)
if(UMANIP_APPSTREAMCLI)
  add_test(NAME installer.MetainfoIsValid
           COMMAND ${UMANIP_APPSTREAMCLI} validate --no-net
                   ${PROJECT_SOURCE_DIR}/installer/org.micromanip.MicroManip.metainfo.xml)
  set_tests_properties(installer.MetainfoIsValid PROPERTIES LABELS unit)
endif()

if(UMANIP_BUILD_BENCH)
  add_subdirectory(bench)
endif()

# The thesis's law on the identified plant settles as table 5.1 (issue 11, identify-plant).
umanip_add_gtest(test_thesis_law_sim
  SOURCES sim/engine/ThesisLawSimTest.cpp
  LIBS umanip_experiments LABELS sim)
target_compile_definitions(test_thesis_law_sim PRIVATE UMANIP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
