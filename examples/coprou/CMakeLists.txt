# The `coprou` tool: main.cpp plus one cmd_*.cpp per subcommand (each registers itself).
file(GLOB COPROU_TOOL_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
add_executable(coprou_tool ${COPROU_TOOL_SOURCES})
set_target_properties(coprou_tool PROPERTIES OUTPUT_NAME coprou)
target_link_libraries(coprou_tool PRIVATE coprou::coprou)
target_include_directories(coprou_tool PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
