cmake_minimum_required(VERSION 3.18...3.30)
project(hiviz_core LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
# ISO C++ (no GNU extensions): GCC then keeps -ffp-contract=off semantics, see below.
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.11 COMPONENTS Interpreter Development.Module REQUIRED)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
find_package(nanobind CONFIG REQUIRED)

file(GLOB HIVIZ_CORE_SOURCES CONFIGURE_DEPENDS renderer/core/src/*.cpp)
list(FILTER HIVIZ_CORE_SOURCES EXCLUDE REGEX "_test\\.cpp$")

# The algorithms, as a static library so the extension and the C++ tests share one build.
add_library(hiviz_core STATIC ${HIVIZ_CORE_SOURCES})
target_include_directories(hiviz_core PUBLIC renderer/core/src)
set_target_properties(hiviz_core PROPERTIES POSITION_INDEPENDENT_CODE ON)
target_compile_options(hiviz_core PRIVATE
  -O3
  # Bit-identical windows and algorithms need every sample's depth computed by the same
  # instruction sequence; fused multiply-adds chosen per call site would break that.
  -ffp-contract=off
  -Wall -Wextra)

# x86-64-v2 (2009 on: SSE4.2, POPCNT): coverage masks count bits with one instruction instead of
# a libgcc call (tiling 4 % faster). No FMA below v3, so -ffp-contract=off stays moot. Set
# HIVIZ_ARCH to another -march value, or to "" for the compiler's default.
include(CheckCXXCompilerFlag)
if(CMAKE_SYSTEM_PROCESSOR MATCHES "^(x86_64|AMD64|amd64)$")
  set(HIVIZ_ARCH "x86-64-v2" CACHE STRING "-march for the core (empty: compiler default)")
else()
  set(HIVIZ_ARCH "" CACHE STRING "-march for the core (empty: compiler default)")
endif()
if(HIVIZ_ARCH)
  check_cxx_compiler_flag("-march=${HIVIZ_ARCH}" HIVIZ_HAS_ARCH)
  if(HIVIZ_HAS_ARCH)
    target_compile_options(hiviz_core PRIVATE "-march=${HIVIZ_ARCH}")
  endif()
endif()

# NB_STATIC: link nanobind's runtime into the module (one module, nothing shared to version).
nanobind_add_module(_core NB_STATIC renderer/core/bindings/module.cpp)
target_link_libraries(_core PRIVATE hiviz_core)
target_compile_options(_core PRIVATE -O3 -ffp-contract=off)
install(TARGETS _core LIBRARY DESTINATION renderer)

# The typed stub for the module, generated rather than written by hand.
nanobind_add_stub(_core_stub MODULE _core OUTPUT _core.pyi
  PYTHON_PATH $<TARGET_FILE_DIR:_core> DEPENDS _core MARKER_FILE py.typed)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/_core.pyi ${CMAKE_CURRENT_BINARY_DIR}/py.typed DESTINATION renderer)
