# isoneedle::core — pure mechanics and math: no Vulkan, no files, no threads.
file(GLOB_RECURSE ISONEEDLE_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(isoneedle_core ${ISONEEDLE_CORE_SOURCES})
add_library(isoneedle::core ALIAS isoneedle_core)
set_target_properties(isoneedle_core PROPERTIES EXPORT_NAME core OUTPUT_NAME isoneedle_core)
target_include_directories(isoneedle_core PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(isoneedle_core PUBLIC Eigen3::Eigen PRIVATE $<BUILD_INTERFACE:isoneedle_warnings>)
target_compile_features(isoneedle_core PUBLIC cxx_std_20)
if(ISONEEDLE_ASSERTS)
  target_compile_definitions(isoneedle_core PUBLIC ISONEEDLE_ENABLE_ASSERTS=1)
endif()
install(TARGETS isoneedle_core EXPORT isoneedleTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR} LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(DIRECTORY include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
