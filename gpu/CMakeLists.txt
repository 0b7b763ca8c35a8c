# isoneedle::gpu — the Vulkan compliance backend: context, RAII wrappers, pipelines, shaders.
# Public headers never include vulkan.h; Vulkan is a private dependency.
find_package(Vulkan REQUIRED)
include(EmbedShaders)

file(GLOB ISONEEDLE_GPU_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
file(GLOB ISONEEDLE_GPU_SHADERS CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/shaders/*.comp)

add_library(isoneedle_gpu ${ISONEEDLE_GPU_SOURCES})
add_library(isoneedle::gpu ALIAS isoneedle_gpu)
set_target_properties(isoneedle_gpu PROPERTIES EXPORT_NAME gpu OUTPUT_NAME isoneedle_gpu)
target_include_directories(isoneedle_gpu PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(isoneedle_gpu
  PUBLIC isoneedle::core
  PRIVATE Vulkan::Vulkan $<BUILD_INTERFACE:isoneedle_warnings>)
target_compile_features(isoneedle_gpu PUBLIC cxx_std_20)
# Vulkan structs are value-initialised as `T info{VK_STRUCTURE_TYPE_...}`: the rest is zero by the language.
target_compile_options(isoneedle_gpu PRIVATE $<$<CXX_COMPILER_ID:GNU,Clang>:-Wno-missing-field-initializers>)
isoneedle_embed_shaders(isoneedle_gpu ${ISONEEDLE_GPU_SHADERS})

install(TARGETS isoneedle_gpu EXPORT isoneedleTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR} LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(DIRECTORY include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
