#pragma once
/// The 3D picture of a run (docs/outputs.md "view.png"): the organ's surface coloured by von
/// Mises stress, the needle, the planned path, the target and the coupling points coloured by
/// force, from the run's VTU frames. Drawn by the package's module isoneedle.view (matplotlib),
/// embedded in the library and run as a child process.
#include <atomic>
#include <filesystem>
#include <string>

namespace isoneedle::host {

struct ViewOptions {
  std::filesystem::path run_dir;            ///< a run's output folder, with vtu/run.pvd
  int frame = -1;                           ///< the frame drawn; negative: from the end (-1 the last)
  bool gif = false;                         ///< also view.gif, every frame (at most 40; needs Pillow)
  std::string python = "/usr/bin/python3";  ///< with matplotlib, numpy and meshio
  const std::atomic<bool>* stop = nullptr;  ///< a stop request kills the drawing (Error)
};

/// Writes `run_dir/view.png` (and `view.gif`), the drawing's output in `run_dir/view.log`; returns
/// the PNG's path. InputError naming the file when `run_dir` has no `vtu/run.pvd`; Error naming the
/// interpreter, how it ended and the log's tail when the drawing fails.
std::filesystem::path write_view(const ViewOptions& options);

}  // namespace isoneedle::host
