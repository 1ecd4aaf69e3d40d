# SPDX-License-Identifier: GPL-3.0-or-later
cmake_minimum_required(VERSION 3.25)
project(MicroManip VERSION 0.1.0 DESCRIPTION "Automated micromanipulation under an optical microscope"
        LANGUAGES CXX)

# ---- options (one block) -------------------------------------------------------------------------
option(UMANIP_BUILD_TESTS "Build the GoogleTest suites" ON)
option(UMANIP_BUILD_BENCH "Build the Google Benchmark programs in tests/bench" ON)
option(UMANIP_BUILD_GUI "Build the Qt GUI (ui/ and the micromanip executable)" ON)
option(UMANIP_WARNINGS_AS_ERRORS "Treat compiler warnings as errors (ON in CI)" OFF)
option(UMANIP_BUILD_HW_TESTS "Build tests that need real hardware (never in CI)" OFF)
set(UMANIP_WITH_ARAVIS "AUTO" CACHE STRING "GenICam cameras through Aravis: ON, OFF or AUTO")
set(UMANIP_SANITIZERS "" CACHE STRING "Comma-separated -fsanitize= list, e.g. address,undefined")

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
set(CMAKE_LIBRARY_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/lib)
set(CMAKE_ARCHIVE_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/lib)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "" FORCE)
endif()

find_program(UMANIP_CCACHE ccache)
if(UMANIP_CCACHE AND NOT CMAKE_CXX_COMPILER_LAUNCHER)
  set(CMAKE_CXX_COMPILER_LAUNCHER ${UMANIP_CCACHE})
endif()

# ---- dependencies (Debian 12 packages only) ------------------------------------------------------
find_package(Threads REQUIRED)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs)
find_package(nlohmann_json 3 REQUIRED)
if(UMANIP_BUILD_GUI)
  find_package(Qt6 6.4 REQUIRED COMPONENTS Core Gui Widgets PrintSupport Test)
  find_package(QCustomPlotQt6 REQUIRED)
endif()
if(NOT UMANIP_WITH_ARAVIS STREQUAL "OFF")
  find_package(PkgConfig)
  if(PkgConfig_FOUND)
    pkg_check_modules(ARAVIS IMPORTED_TARGET aravis-0.8)
  endif()
  if(UMANIP_WITH_ARAVIS STREQUAL "ON" AND NOT ARAVIS_FOUND)
    message(FATAL_ERROR "UMANIP_WITH_ARAVIS=ON but aravis-0.8 was not found (apt install libaravis-dev)")
  endif()
endif()

# ---- warnings, sanitizers ------------------------------------------------------------------------
add_library(umanip_warnings INTERFACE)
target_compile_options(umanip_warnings INTERFACE -Wall -Wextra -Wpedantic -Wshadow=local
                       $<$<BOOL:${UMANIP_WARNINGS_AS_ERRORS}>:-Werror>)
if(UMANIP_SANITIZERS)
  add_compile_options(-fsanitize=${UMANIP_SANITIZERS} -fno-omit-frame-pointer)
  add_link_options(-fsanitize=${UMANIP_SANITIZERS})
endif()

# umanip_module(NAME SOURCES ... LIBS ...): one static library of a layer. Includes are rooted at
# the repository top, so code writes #include "devices/api/Camera.h" or "core/vision/...".
function(umanip_module name)
  cmake_parse_arguments(M "" "" "SOURCES;LIBS" ${ARGN})
  add_library(${name} STATIC ${M_SOURCES})
  target_include_directories(${name} PUBLIC ${PROJECT_SOURCE_DIR} ${PROJECT_BINARY_DIR}/generated)
  target_link_libraries(${name} PUBLIC ${M_LIBS} PRIVATE umanip_warnings)
endfunction()

configure_file(app/Version.h.in ${PROJECT_BINARY_DIR}/generated/app/Version.h @ONLY)

add_subdirectory(devices)
add_subdirectory(core)
if(UMANIP_BUILD_GUI)
  add_subdirectory(ui)
endif()
add_subdirectory(app)
if(UMANIP_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
add_subdirectory(installer)
