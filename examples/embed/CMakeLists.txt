# An out-of-tree program embedding isoneedle: configure it against an installed package with
#   cmake -S examples/embed -B build-embed -DCMAKE_PREFIX_PATH=<install prefix>
cmake_minimum_required(VERSION 3.25)
project(isoneedle_embed LANGUAGES CXX)

find_package(isoneedle 0.1 CONFIG REQUIRED)

add_executable(embed main.cpp)
target_link_libraries(embed PRIVATE isoneedle::host)
# The scenario shipped with the package, used when no path is given on the command line.
target_compile_definitions(embed PRIVATE
  EMBED_DEFAULT_SCENARIO="${isoneedle_SCENARIO_DIR}/gel_straight.jsonc")
