# Built at install time by scikit-build-core (pyproject.toml): the compiled MPC step into
# solvers/mpc, and the scenarios as package data (orchestrator/scenarios).  The FMUs are not built
# here: `orchestrator export` builds them with FMPy's CMake build from plant_models/.
cmake_minimum_required(VERSION 3.18)
project(cstr_orchestrator LANGUAGES C CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
add_subdirectory(solvers/mpc/cpp)
install(DIRECTORY scenarios/ DESTINATION orchestrator/scenarios)
