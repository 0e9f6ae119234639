# The `coprou` tool: main.cpp plus one cmd_*.cpp per subcommand (each registers itself).
file(GLOB COPROU_TOOL_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_executable(coprou_tool ${COPROU_TOOL_SOURCES})
set_target_properties(coprou_tool PROPERTIES OUTPUT_NAME coprou)
target_link_libraries(coprou_tool PRIVATE coprou::coprou)
target_include_directories(coprou_tool PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
# The tool trains networks on this CPU, so it is built for it (AVX2/AVX-512 where present); the
# headers themselves stay generic. Off: a portable binary (for another machine).
option(COPROU_TOOL_NATIVE "Build the coprou tool with -march=native" ON)
if(COPROU_TOOL_NATIVE AND CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(coprou_tool PRIVATE -march=native)
endif()
