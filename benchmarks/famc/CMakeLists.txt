# Builds the parts of the openFAMC sources (MPEG-4 AFX FAMC reference software, github.com/RufaelDev/openFAMC)
# that benchmarks/famc.py runs, on Linux: FAMCEncoder, FAMCDecoder (VRML 2.0 interpolator in, .mp4 stream out)
# and test_o3dgc (the SC3DMC/TFAN static-mesh coder of the same sources, for the first frame).
# The sources are not part of this repository: pass -DFAMC_SRC=/path/to/openFAMC (build.sh does).
cmake_minimum_required(VERSION 3.10)
project(famc_reference CXX C)

if(NOT FAMC_SRC)
  message(FATAL_ERROR "set -DFAMC_SRC to the openFAMC source tree")
endif()
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()
# The sources are MSVC 2010 C++: enum names used as scopes (valid from C++11), headers reached
# transitively (famc_compat.h), and code GCC rejects unless -fpermissive.
set(CMAKE_CXX_STANDARD 11)
set(CMAKE_CXX_EXTENSIONS ON)
set(CMAKE_CXX_FLAGS "${CMAKE_CXX_FLAGS} -w -fpermissive -fno-strict-aliasing -include ${CMAKE_CURRENT_SOURCE_DIR}/famc_compat.h")
set(CMAKE_C_FLAGS "${CMAKE_C_FLAGS} -w")

# Headers the Windows build finds case-insensitively; build.sh makes this directory of symlinks.
include_directories(BEFORE ${CMAKE_BINARY_DIR}/case_shim)

file(GLOB BASE_SOURCES ${FAMC_SRC}/BaseFAMC/*.cpp)
add_library(BaseFAMC STATIC ${BASE_SOURCES})
target_include_directories(BaseFAMC PUBLIC ${FAMC_SRC}/BaseFAMC ${FAMC_SRC}/Commun)

file(GLOB LD_SOURCES ${FAMC_SRC}/ld3dmc/*.cpp ${FAMC_SRC}/ld3dmc/*.cc)
add_library(ld3dmc STATIC ${LD_SOURCES})
target_include_directories(ld3dmc PUBLIC ${FAMC_SRC}/ld3dmc ${FAMC_SRC}/Commun ${FAMC_SRC}/BaseFAMC
                           ${FAMC_SRC}/FAMCEncoder ${FAMC_SRC}/FAMCDecoder)

file(GLOB COMMUN_SOURCES ${FAMC_SRC}/Commun/*.cpp)
add_library(famc_commun STATIC ${COMMUN_SOURCES})
target_include_directories(famc_commun PUBLIC ${FAMC_SRC}/Commun ${FAMC_SRC}/BaseFAMC ${FAMC_SRC}/ld3dmc)

add_executable(FAMCEncoder ${FAMC_SRC}/FAMCEncoder/famc.cpp ${FAMC_SRC}/FAMCEncoder/FAMCEncoder.cpp)
target_include_directories(FAMCEncoder PRIVATE ${FAMC_SRC}/FAMCEncoder)
target_link_libraries(FAMCEncoder famc_commun ld3dmc BaseFAMC famc_commun ld3dmc BaseFAMC)

add_executable(FAMCDecoder ${FAMC_SRC}/FAMCDecoder/famc.cpp ${FAMC_SRC}/FAMCDecoder/FAMCDecoder.cpp)
target_include_directories(FAMCDecoder PRIVATE ${FAMC_SRC}/FAMCDecoder)
target_link_libraries(FAMCDecoder famc_commun ld3dmc BaseFAMC famc_commun ld3dmc BaseFAMC)

set(O3DGC ${FAMC_SRC}/o3dg)
file(GLOB O3DGC_SOURCES ${O3DGC}/o3dgc_common_lib/src/*.cpp ${O3DGC}/o3dgc_encode_lib/src/*.cpp
     ${O3DGC}/o3dgc_decode_lib/src/*.cpp)
add_executable(test_o3dgc ${O3DGC}/test/src/main.cpp ${O3DGC_SOURCES})
target_include_directories(test_o3dgc PRIVATE ${O3DGC}/o3dgc_common_lib/inc ${O3DGC}/o3dgc_encode_lib/inc
                           ${O3DGC}/o3dgc_decode_lib/inc)
