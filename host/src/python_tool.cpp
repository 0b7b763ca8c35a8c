// The embedded Python tools (see python_tool.hpp).
#include "python_tool.hpp"

#include <fmt/format.h>

#include "child_process.hpp"
#include "python_tools.hpp"  // generated: the sources

namespace isoneedle::host::detail {

const char* python_tool_source(PythonTool tool) {
  return tool == PythonTool::plot ? plot_module_source : view_module_source;
}

std::string run_python_tool(const PythonToolRun& run) {
  ChildRun child;
  child.args = {run.python, "-I", "-c", python_tool_source(run.tool)};
  child.args.insert(child.args.end(), run.args.begin(), run.args.end());
  child.log = run.log;
  child.stop = run.stop;
  child.name = run.name;
  child.hint = ": set --python to a python3 with matplotlib, numpy and meshio (Debian's python3-matplotlib, "
               "python3-numpy, python3-meshio)";
  child.interrupted = run.interrupted;
  const ChildEnd end = run_child(child);
  if (end.kind == ChildEnd::Kind::exited && end.value == 0) return {};
  std::string tail = read_log_head(run.log);
  if (tail.size() > 600) tail = "..." + tail.substr(tail.size() - 600);
  const std::string how = end.kind == ChildEnd::Kind::exited      ? fmt::format("exit code {}", end.value)
                          : end.kind == ChildEnd::Kind::signaled ? fmt::format("killed by signal {}", end.value)
                          : end.kind == ChildEnd::Kind::timed_out ? fmt::format("ran longer than {} s", child.timeout_s)
                                                                   : std::string("wrote more than 16 MiB of log");
  return fmt::format("{} ({}); {}: {}", run.python, how, run.log.string(), tail);
}

}  // namespace isoneedle::host::detail
