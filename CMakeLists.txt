cmake_minimum_required(VERSION 3.18)
project(pcnmpc LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "" FORCE)
endif()
option(PCNMPC_NATIVE "Compile with -march=native (benchmarks only; the wheel stays portable)" OFF)

message(STATUS "pcnmpc: building the C++ core and its Python extension (a few minutes on 2 cores)")
find_package(Python COMPONENTS Interpreter Development.Module REQUIRED)
find_package(pybind11 CONFIG REQUIRED)

# Eigen: a system install (Debian's libeigen3-dev) or the cmeel-eigen wheel.
find_package(Eigen3 3.3 CONFIG QUIET)
if(NOT Eigen3_FOUND)
  execute_process(
    COMMAND "${Python_EXECUTABLE}" -c
            "import cmeel, os; print(os.path.join(os.path.dirname(list(cmeel.__path__)[0]), 'cmeel.prefix'))"
    OUTPUT_VARIABLE CMEEL_PREFIX OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
  find_package(Eigen3 3.3 CONFIG REQUIRED HINTS "${CMEEL_PREFIX}")
endif()

# The core: Eigen only, no Python.
file(GLOB PCNMPC_CORE_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/cpp/src/*.cpp")
add_library(pcnmpc_core STATIC ${PCNMPC_CORE_SOURCES})
target_include_directories(pcnmpc_core PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/cpp/include")
find_package(Threads REQUIRED)
target_link_libraries(pcnmpc_core PUBLIC Eigen3::Eigen Threads::Threads)
set_target_properties(pcnmpc_core PROPERTIES POSITION_INDEPENDENT_CODE ON)
target_compile_options(pcnmpc_core PRIVATE -Wall -Wextra)
if(PCNMPC_NATIVE)
  target_compile_options(pcnmpc_core PUBLIC -march=native)
endif()
# The rendered camera's per-pixel float32 arithmetic must round as NumPy's does: no contraction
# into fused multiply-adds (possible with -march=native); sqrt without errno, to vectorise.
set_source_files_properties("${CMAKE_CURRENT_SOURCE_DIR}/cpp/src/rendered_frame.cpp"
  PROPERTIES COMPILE_OPTIONS "-ffp-contract=off;-fno-math-errno")
# MuJoCo's headers from its Python package (a build requirement): the physics stepper calls the
# C API of the libmujoco that package loads (dlopen at run time, nothing linked). Without them
# the stepper is left out and the world steps in Python.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c
          "import mujoco, os; print(os.path.join(os.path.dirname(mujoco.__file__), 'include'))"
  OUTPUT_VARIABLE PCNMPC_MUJOCO_INCLUDE OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
if(PCNMPC_MUJOCO_INCLUDE AND EXISTS "${PCNMPC_MUJOCO_INCLUDE}/mujoco/mujoco.h")
  message(STATUS "pcnmpc: MuJoCo headers in ${PCNMPC_MUJOCO_INCLUDE}")
  set_source_files_properties("${CMAKE_CURRENT_SOURCE_DIR}/cpp/src/mujoco_stepper.cpp"
    PROPERTIES INCLUDE_DIRECTORIES "${PCNMPC_MUJOCO_INCLUDE}" COMPILE_DEFINITIONS PCNMPC_WITH_MUJOCO)
  target_link_libraries(pcnmpc_core PUBLIC ${CMAKE_DL_LIBS})
else()
  message(WARNING "pcnmpc: MuJoCo's Python package not found at build time: the world steps in Python")
endif()

# The bindings: the only place that knows pybind11.
file(GLOB PCNMPC_BIND_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/cpp/bindings/*.cpp")
pybind11_add_module(_core ${PCNMPC_BIND_SOURCES})
target_link_libraries(_core PRIVATE pcnmpc_core)
install(TARGETS _core DESTINATION pcnmpc)

# Platform files and the paper's scenarios ship with the package, so that `pcnmpc demo` and the
# examples work after `pip install` too (pcnmpc.resources finds them, or the source tree's copies).
install(DIRECTORY models/ DESTINATION pcnmpc/data/models FILES_MATCHING PATTERN "*.yaml" PATTERN "*.xml" PATTERN "*.md")
# The example scripts too (`pcnmpc examples --copy DIR` hands them out with the scenarios).
install(DIRECTORY examples/ DESTINATION pcnmpc/data/examples
        FILES_MATCHING PATTERN "*.yaml" PATTERN "*.py" PATTERN "__pycache__" EXCLUDE)
