cmake_minimum_required(VERSION 3.16)
project(fivebar_ros)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

# Interfaces: generated Python types land in the fivebar_ros Python package (fivebar_ros.msg).
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/RollingState.msg"
  "msg/ControllerStatus.msg"
  DEPENDENCIES std_msgs builtin_interfaces
)
ament_export_dependencies(rosidl_default_runtime)

# When the Python venv lives inside this source tree (.venv/, the PyPI-wheel setup), FindPython3
# reports numpy's include directory under the source directory, and CMake refuses to export a
# target whose INTERFACE_INCLUDE_DIRECTORIES is "prefixed in the source directory". Such entries are
# only needed while building, so keep them for the build and drop them from the exported target.
set(_fivebar_py_target ${PROJECT_NAME}__rosidl_generator_py)
if(TARGET ${_fivebar_py_target})
  get_target_property(_fivebar_dirs ${_fivebar_py_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(_fivebar_dirs)
    set(_fivebar_fixed_dirs "")
    foreach(_dir IN LISTS _fivebar_dirs)
      string(FIND "${_dir}" "${CMAKE_CURRENT_SOURCE_DIR}/" _pos)
      if(_pos EQUAL 0)
        list(APPEND _fivebar_fixed_dirs "$<BUILD_INTERFACE:${_dir}>")
      else()
        list(APPEND _fivebar_fixed_dirs "${_dir}")
      endif()
    endforeach()
    set_property(TARGET ${_fivebar_py_target}
      PROPERTY INTERFACE_INCLUDE_DIRECTORIES "${_fivebar_fixed_dirs}")
  endif()
endif()

# The package's own Python modules, into the same fivebar_ros Python package.
# Not ament_python_install_package(): rosidl_generator_py already calls it for fivebar_ros and Jazzy
# cannot take a second call (ros2/rosidl_python#141). This rule must come after
# rosidl_generate_interfaces so that our __init__.py replaces the generated (empty) one.
install(DIRECTORY fivebar_ros/
  DESTINATION ${PYTHON_INSTALL_DIR}/${PROJECT_NAME}
  PATTERN "__pycache__" EXCLUDE
  PATTERN "*.pyc" EXCLUDE
  PATTERN "_config" EXCLUDE
)

# Node executables where `ros2 run fivebar_ros <name>` looks.
install(PROGRAMS
  scripts/nodes/driver
  scripts/nodes/estimator
  scripts/nodes/controller
  scripts/nodes/mock_driver
  scripts/nodes/estimator_controller
  scripts/nodes/robot
  scripts/nodes/excitation
  DESTINATION lib/${PROJECT_NAME}
)

# User command-line tools.
install(PROGRAMS
  scripts/bin/fivebar-sim
  scripts/bin/fivebar-plan
  scripts/bin/fivebar-singularity-map
  scripts/bin/fivebar-trial
  scripts/bin/fivebar-plot
  scripts/bin/fivebar-robustness
  scripts/bin/fivebar-calibrate
  scripts/bin/fivebar-identify
  scripts/bin/fivebar-emulator
  DESTINATION bin
)

# (launch/ keeps its .gitkeep until it has launch files: an empty directory is not installed.)
install(DIRECTORY config launch msg
  DESTINATION share/${PROJECT_NAME}
)

if(BUILD_TESTING)
  find_package(ament_cmake_pytest REQUIRED)
  # One pytest run over test/ against the installed package. The working directory stays the
  # build directory: `python -m pytest` puts it on sys.path, and the source tree's fivebar_ros/
  # (which has no generated fivebar_ros.msg) must not shadow the installed one.
  ament_add_pytest_test(pytest test
    TIMEOUT 1200
  )
endif()

ament_package()
