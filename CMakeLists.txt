# ccjax's build (scikit-build-core): the Python package, plus the native CPU kernel
# (ccjax/_eval/_native, C++17 + nanobind + the XLA FFI headers of jaxlib) where a C++
# compiler is found. Without one (or with -C cmake.define.CCJAX_NATIVE=OFF) the install
# still succeeds and ccjax runs its pure-XLA kernel.
cmake_minimum_required(VERSION 3.18)
project(ccjax LANGUAGES NONE)

option(CCJAX_NATIVE "Build the native CPU kernel (needs a C++17 compiler)" ON)

function(ccjax_skip_native reason)
  message(WARNING "ccjax: not building the native kernel (${reason}); "
                  "ccjax will use its pure-XLA kernel")
endfunction()

if(NOT CCJAX_NATIVE)
  message(STATUS "ccjax: native kernel disabled (CCJAX_NATIVE=OFF)")
  return()
endif()

include(CheckLanguage)
check_language(CXX)
if(NOT CMAKE_CXX_COMPILER)
  ccjax_skip_native("no C++ compiler found")
  return()
endif()
enable_language(CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.11 COMPONENTS Interpreter Development.Module)
if(NOT Python_FOUND)
  ccjax_skip_native("no Python development headers")
  return()
endif()

# nanobind and the XLA FFI headers come from the build environment (pyproject.toml's
# [build-system] requires: nanobind, jax/jaxlib pinned to the oldest supported jax).
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_VARIABLE nanobind_ROOT OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE nb_rc)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c "import jax.ffi; print(jax.ffi.include_dir())"
  OUTPUT_VARIABLE XLA_FFI_INCLUDE_DIR OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE jax_rc)
if(NOT nb_rc EQUAL 0)
  ccjax_skip_native("nanobind not importable in the build environment")
  return()
endif()
if(NOT jax_rc EQUAL 0 OR NOT EXISTS "${XLA_FFI_INCLUDE_DIR}/xla/ffi/api/ffi.h")
  ccjax_skip_native("jax.ffi headers not found in the build environment")
  return()
endif()
find_package(nanobind CONFIG REQUIRED)
message(STATUS "ccjax: XLA FFI headers from ${XLA_FFI_INCLUDE_DIR}")

# NOMINSIZE: optimise for speed (nanobind defaults to -Os)
nanobind_add_module(_native NB_STATIC NOMINSIZE csrc/native.cc)
target_include_directories(_native PRIVATE "${XLA_FFI_INCLUDE_DIR}")
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  # no FMA contraction: the same rounding as the XLA kernel (and portable code: no -march)
  target_compile_options(_native PRIVATE -ffp-contract=off -Wall)
endif()
find_package(Threads REQUIRED)
target_link_libraries(_native PRIVATE Threads::Threads)
install(TARGETS _native LIBRARY DESTINATION ccjax/_eval)
