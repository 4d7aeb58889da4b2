# The MuJoCo world of gcvla_sim (sim/mujoco/README.md): a small C++ library
# over libmujoco with EGL offscreen rendering, its Python module
# (gcvla_mujoco, pybind11) and a C++ example that drives PolicyClient from
# inside the simulator. Built when the top-level CMakeLists finds libmujoco
# (deploy/install-deps.sh installs it).
find_package(OpenGL REQUIRED COMPONENTS EGL)
add_library(gcvla_libmujoco INTERFACE)
target_include_directories(gcvla_libmujoco INTERFACE ${GCVLA_MUJOCO_INCLUDE_DIR})
target_link_libraries(gcvla_libmujoco INTERFACE ${GCVLA_MUJOCO_LIBRARY})

add_library(gcvla_mujoco_world STATIC egl_context.cc gantry_arm.cc mujoco_world.cc)
set_target_properties(gcvla_mujoco_world PROPERTIES
  POSITION_INDEPENDENT_CODE ON)
target_link_libraries(gcvla_mujoco_world PUBLIC
  gcvla_libmujoco OpenGL::EGL absl::status absl::statusor absl::strings
  absl::str_format absl::span)
# Where the scenes are, for the example and the tests.
target_compile_definitions(gcvla_mujoco_world PUBLIC
  GCVLA_MUJOCO_SCENE_DIR="${CMAKE_SOURCE_DIR}/sim/gcvla_sim/mujoco_scenes")

# The Python module: build/sim/mujoco/gcvla_mujoco.<abi>.so; put this
# directory on PYTHONPATH (gcvla_sim.mujoco_world imports it).
# Debian's /usr/bin/python3 is the interpreter with numpy (a python3 earlier
# on PATH may be another build): its ABI is the module's.
if(NOT Python3_EXECUTABLE AND EXISTS /usr/bin/python3)
  set(Python3_EXECUTABLE /usr/bin/python3)
endif()
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module)
set(PYBIND11_FINDPYTHON ON)
find_package(pybind11 CONFIG REQUIRED)
pybind11_add_module(gcvla_mujoco python_module.cc)
target_link_libraries(gcvla_mujoco PRIVATE gcvla_mujoco_world)

add_executable(gcvla_sim_episode sim_episode_main.cc)
target_link_libraries(gcvla_sim_episode PRIVATE
  gcvla_mujoco_world gcvla_client_lib absl::flags absl::flags_parse
  absl::flags_usage)
