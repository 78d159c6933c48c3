# The compiled FastMPC step, a Python extension module (solvers.mpc._fastmpc): PIQP header-only on
# Eigen 3, and DAQP's C sources, both from the source distributions of the piqp and daqp versions
# pyproject.toml pins (fetch_sources.py, at configure time; or given: -DPIQP_INCLUDE_DIR and
# -DDAQP_SOURCE_DIR), NumPy's C API for reading the step's arrays.  Built at install time by the
# project's CMakeLists.txt (scikit-build-core), for the generic target of the compiler (no
# -march=native: the wheel runs on any CPU of its platform).
if(NOT PIQP_INCLUDE_DIR OR NOT DAQP_SOURCE_DIR)
  execute_process(
    COMMAND "${Python3_EXECUTABLE}" "${CMAKE_CURRENT_SOURCE_DIR}/fetch_sources.py"
            "${PROJECT_SOURCE_DIR}/pyproject.toml" "${CMAKE_BINARY_DIR}/solver-sources"
    RESULT_VARIABLE fetch_result ERROR_VARIABLE fetch_error)
  if(NOT fetch_result EQUAL 0)
    message(FATAL_ERROR "${fetch_error}")
  endif()
  include("${CMAKE_BINARY_DIR}/solver-sources/sources.cmake")
endif()
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
file(GLOB DAQP_SOURCES "${DAQP_SOURCE_DIR}/src/*.c")
add_library(daqp_static STATIC ${DAQP_SOURCES})
target_include_directories(daqp_static PUBLIC "${DAQP_SOURCE_DIR}/include")
# PROFILING: DAQP times its solves (reported as the solver's time)
target_compile_definitions(daqp_static PUBLIC PROFILING)
target_compile_options(daqp_static PRIVATE -O3)
set_target_properties(daqp_static PROPERTIES POSITION_INDEPENDENT_CODE ON)
target_link_libraries(daqp_static PRIVATE m)
Python3_add_library(_fastmpc MODULE WITH_SOABI fast_step.cpp)
target_include_directories(_fastmpc PRIVATE "${PIQP_INCLUDE_DIR}" ${Python3_NumPy_INCLUDE_DIRS})
target_link_libraries(_fastmpc PRIVATE Eigen3::Eigen daqp_static)
target_compile_options(_fastmpc PRIVATE -O3)
install(TARGETS _fastmpc LIBRARY DESTINATION solvers/mpc)
