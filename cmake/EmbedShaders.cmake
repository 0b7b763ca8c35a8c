# isoneedle_embed_shaders(<target> <shader.comp>...)
#
# Compiles each GLSL compute shader with glslangValidator at build time into
#   <current binary dir>/generated/isoneedle/shaders/<name>.spv.h
# holding `const uint32_t isoneedle_spv_<name>[]` (SPIR-V words, `--vn`), and adds the generated
# directory to <target>'s private include path, so a source includes
#   #include <cstdint>
#   #include "isoneedle/shaders/<name>.spv.h"
# Includes from shaders/common/ are tracked through glslang's --depfile (rebuild on edit).
# No .spv file is ever committed: the build tree is the only place SPIR-V exists.
find_program(ISONEEDLE_GLSLANG_VALIDATOR NAMES glslangValidator REQUIRED
             DOC "glslang reference compiler (Debian: glslang-tools)")
set(ISONEEDLE_SHADER_TARGET_ENV vulkan1.1 CACHE STRING "glslangValidator --target-env for the compute shaders")

function(isoneedle_embed_shaders target)
  set(out_dir ${CMAKE_CURRENT_BINARY_DIR}/generated/isoneedle/shaders)
  file(MAKE_DIRECTORY ${out_dir})
  set(headers)
  foreach(src IN LISTS ARGN)
    get_filename_component(name ${src} NAME_WE)
    get_filename_component(src_dir ${src} DIRECTORY)
    set(hdr ${out_dir}/${name}.spv.h)
    add_custom_command(
      OUTPUT ${hdr}
      COMMAND ${ISONEEDLE_GLSLANG_VALIDATOR} -V --target-env ${ISONEEDLE_SHADER_TARGET_ENV}
              --vn isoneedle_spv_${name} -I${src_dir}/common --depfile ${hdr}.d -o ${hdr} ${src}
      MAIN_DEPENDENCY ${src}
      DEPFILE ${hdr}.d
      COMMENT "glslang: ${name}.comp -> ${name}.spv.h"
      VERBATIM)
    list(APPEND headers ${hdr})
  endforeach()
  target_sources(${target} PRIVATE ${headers})
  target_include_directories(${target} PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/generated)
endfunction()
