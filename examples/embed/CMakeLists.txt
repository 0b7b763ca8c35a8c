# An out-of-tree program embedding isoneedle: a 50 Hz control loop (host/control_loop.hpp) that
# closes the loop through a simulated robot. Configure it against an installed package with
#   cmake -S examples/embed -B build-embed -DCMAKE_PREFIX_PATH=<install prefix>
cmake_minimum_required(VERSION 3.25)
project(isoneedle_embed LANGUAGES CXX)

find_package(isoneedle 0.1 CONFIG REQUIRED)

add_executable(embed main.cpp)
target_compile_features(embed PRIVATE cxx_std_20)
target_link_libraries(embed PRIVATE isoneedle::host)
# The scenario shipped with the package that shows contact, puncture and a bend within seconds
# (quickstart.jsonc), used when no path is given on the command line.
target_compile_definitions(embed PRIVATE
  EMBED_DEFAULT_SCENARIO="${isoneedle_SCENARIO_DIR}/quickstart.jsonc")
