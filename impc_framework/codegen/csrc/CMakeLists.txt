# The generated controller: the library impc, and the example closed loop.
cmake_minimum_required(VERSION 3.10)
project(impc_controller C)
set(CMAKE_C_STANDARD 99)
add_library(daqp STATIC IMPORTED)
set_target_properties(daqp PROPERTIES
    IMPORTED_LOCATION ${CMAKE_CURRENT_SOURCE_DIR}/daqp/lib/libdaqpstat.a
    INTERFACE_INCLUDE_DIRECTORIES ${CMAKE_CURRENT_SOURCE_DIR}/daqp/include)
add_library(impc STATIC impc_core.c impc_model.c impc_functions.c)
target_compile_definitions(impc PRIVATE _POSIX_C_SOURCE=199309L)
target_include_directories(impc PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(impc PUBLIC daqp m)
add_executable(example example_main.c)
target_link_libraries(example impc)
