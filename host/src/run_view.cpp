// The 3D picture of a run (see run_view.hpp).
#include "isoneedle/host/run_view.hpp"

#include <fmt/format.h>

#include "isoneedle/core/error.hpp"
#include "output_files.hpp"
#include "python_tool.hpp"

namespace isoneedle::host {

std::filesystem::path write_view(const ViewOptions& options) {
  const std::filesystem::path pvd = options.run_dir / "vtu" / "run.pvd";
  std::error_code ec;
  if (!std::filesystem::is_regular_file(pvd, ec))
    throw InputError(pvd.string(), "no VTU collection here: run with --vtu (or output.vtu = true) to write frames");
  const std::filesystem::path png = options.run_dir / "view.png";
  detail::remove_stale_output(png);
  if (options.gif) detail::remove_stale_output(options.run_dir / "view.gif");
  detail::PythonToolRun view;
  view.tool = detail::PythonTool::view;
  view.python = options.python;
  view.args = {options.run_dir.string(), "--frame", std::to_string(options.frame)};
  if (options.gif) view.args.emplace_back("--gif");
  view.log = options.run_dir / "view.log";
  view.stop = options.stop;
  view.name = "the viewer";
  view.interrupted = "drawing the 3D picture interrupted (stop requested)";
  const std::string failure = detail::run_python_tool(view);
  if (!failure.empty()) throw Error("the 3D picture failed: " + failure);
  if (!std::filesystem::is_regular_file(png, ec) || std::filesystem::file_size(png, ec) == 0)
    throw Error(fmt::format("the 3D picture failed: {} exited 0 but wrote no {}", options.python, png.string()));
  return png;
}

}  // namespace isoneedle::host
