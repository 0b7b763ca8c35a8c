# gpu/ — the Vulkan compliance backend (added by the GPU issue).
