#pragma once
// The Python tools of the package (python/isoneedle/plot.py, view.py), embedded at configure time so
// that the installed tool needs no source tree, and run as `python -I -c SOURCE ARGS…`: nothing is
// copied into an output folder, and with -I neither that folder, the working directory, the user's
// site-packages nor PYTHON* variables reach sys.path (only the system's modules are imported). The
// same files are `python3 -m isoneedle.plot` / `isoneedle.view` for a user.
#include <atomic>
#include <filesystem>
#include <string>
#include <vector>

namespace isoneedle::host::detail {

enum class PythonTool { plot, view };

/// How to run one tool, and how its messages name it.
struct PythonToolRun {
  PythonTool tool = PythonTool::plot;
  std::string python = "/usr/bin/python3";
  std::vector<std::string> args;            ///< after the source, e.g. the output folder
  std::filesystem::path log;                ///< stdout and stderr
  const std::atomic<bool>* stop = nullptr;  ///< a stop request kills it (Error `interrupted`)
  std::string name;                         ///< "the plotter", "the viewer"
  std::string interrupted;                  ///< the Error's message on a stop request
};

/// The embedded source of `tool`.
const char* python_tool_source(PythonTool tool);

/// Runs the tool (run_child: bounded to 600 s and a 16 MiB log). Returns an empty string on
/// success, else why it failed: the interpreter, how it ended and the log's last 600 bytes.
/// Throws Error when the interpreter cannot be started (naming --python) and on a stop request.
std::string run_python_tool(const PythonToolRun& run);

}  // namespace isoneedle::host::detail
