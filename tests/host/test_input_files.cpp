// Untrusted input files: what read_mesh (and the per-format readers) and load_scenario do with a
// path that is not an ordinary file, a file over the size limit, and a file that cannot be opened.
// Each case must be an InputError naming the file and what was expected, raised before the file is
// opened for reading (a FIFO must not block, /dev/zero must not be read forever).
#include <fcntl.h>
#include <gtest/gtest.h>
#include <sys/stat.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <future>
#include <optional>
#include <string>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/mesh_reader.hpp"
#include "isoneedle/host/scenario.hpp"

namespace isoneedle::host {
namespace {

namespace fs = std::filesystem;

const fs::path k_source = fs::path(ISONEEDLE_SOURCE_DIR);
const fs::path k_one_tet = k_source / "tests" / "data" / "scenarios" / "one_tet.msh";
constexpr const char* k_limit_variable = "ISONEEDLE_MAX_INPUT_BYTES";

fs::path scratch(const std::string& name) {
  const fs::path dir = fs::path(ISONEEDLE_BINARY_DIR) / "test_scratch" / "input_files" / name;
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

void write_file(const fs::path& file, const std::string& text) {
  std::ofstream out(file, std::ios::binary);
  out << text;
  ASSERT_TRUE(out.good()) << file;
}

/// Sets (or, with nullopt, unsets) an environment variable for the scope; restores it after.
class ScopedEnvironment {
public:
  ScopedEnvironment(std::string name, const std::optional<std::string>& value) : m_name(std::move(name)) {
    if (const char* old = std::getenv(m_name.c_str())) m_old = old;
    set(value);
  }
  ~ScopedEnvironment() { set(m_old); }
  ScopedEnvironment(const ScopedEnvironment&) = delete;
  ScopedEnvironment& operator=(const ScopedEnvironment&) = delete;

private:
  void set(const std::optional<std::string>& value) const {
    if (value)
      ::setenv(m_name.c_str(), value->c_str(), 1);
    else
      ::unsetenv(m_name.c_str());
  }
  std::string m_name;
  std::optional<std::string> m_old;
};

/// Runs `read`, expecting an InputError whose where() is `where` and whose message contains every
/// piece of `pieces`.
void expect_input_error(const std::function<void()>& read, const std::string& where,
                        std::initializer_list<std::string> pieces) {
  try {
    read();
    ADD_FAILURE() << "no error; expected " << where;
  } catch (const InputError& e) {
    EXPECT_EQ(e.where(), where) << e.what();
    for (const std::string& piece : pieces)
      EXPECT_NE(std::string(e.what()).find(piece), std::string::npos) << "message '" << e.what() << "' lacks '" << piece << "'";
  } catch (const std::exception& e) {
    ADD_FAILURE() << "expected an InputError at " << where << ", got: " << e.what();
  }
}

/// Runs `read` on a thread; if it has not finished after `seconds` (it blocks in open() on a FIFO
/// without a writer), opens the FIFO for writing and closes it so the reader sees the end of the
/// file and returns, and fails the test: the reader must not wait for a writer.
void expect_no_hang(const fs::path& fifo, const std::function<void()>& read, double seconds = 5.0) {
  auto done = std::async(std::launch::async, read);
  if (done.wait_for(std::chrono::duration<double>(seconds)) != std::future_status::ready) {
    const int fd = ::open(fifo.c_str(), O_WRONLY | O_NONBLOCK | O_CLOEXEC);
    if (fd >= 0) ::close(fd);
    ADD_FAILURE() << "reading the FIFO " << fifo << " blocked for " << seconds << " s (opened without checking its type)";
  }
  done.get();
}

// ---------------------------------------------------------------------------------------------
// Mesh files.

TEST(MeshInputFile, DirectoryIsNotARegularFile) {
  const fs::path dir = scratch("mesh_directory") / "folder.msh";
  fs::create_directories(dir);
  expect_input_error([&] { read_mesh(dir); }, dir.string(), {"not a regular file", "a directory"});
}

TEST(MeshInputFile, CharacterDeviceIsNotARegularFile) {
  if (!fs::exists("/dev/zero")) GTEST_SKIP() << "no /dev/zero on this system";
  // read_msh: read_mesh would reject the missing extension first.
  expect_input_error([] { read_msh("/dev/zero"); }, "/dev/zero", {"not a regular file", "a character device"});
  expect_input_error([] { read_vtk("/dev/zero"); }, "/dev/zero", {"not a regular file", "a character device"});
}

TEST(MeshInputFile, FifoIsRejectedWithoutBlocking) {
  const fs::path fifo = scratch("mesh_fifo") / "pipe.msh";
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0) << std::strerror(errno);
  expect_no_hang(fifo, [&] { expect_input_error([&] { read_mesh(fifo); }, fifo.string(), {"not a regular file", "a FIFO"}); });
}

TEST(MeshInputFile, SymbolicLinkToAMeshIsRead) {
  const fs::path link = scratch("mesh_symlink") / "link.msh";
  fs::create_symlink(k_one_tet, link);
  EXPECT_EQ(read_mesh(link).tetrahedra.rows(), 1);
}

TEST(MeshInputFile, FileOverTheLimitNamesTheLimitAndTheVariable) {
  const auto size = fs::file_size(k_one_tet);
  ASSERT_GT(size, 64u);
  {
    const ScopedEnvironment limit(k_limit_variable, std::to_string(size - 1));
    expect_input_error([] { read_mesh(k_one_tet); }, k_one_tet.string(),
                       {std::to_string(size) + " bytes", "above the limit of " + std::to_string(size - 1) + " bytes",
                        k_limit_variable});
  }
  {
    const ScopedEnvironment limit(k_limit_variable, std::to_string(size));  // exactly at the limit: read
    EXPECT_EQ(read_mesh(k_one_tet).tetrahedra.rows(), 1);
  }
  {
    const ScopedEnvironment limit(k_limit_variable, "lots");
    expect_input_error([] { read_mesh(k_one_tet); }, k_limit_variable, {"expected a whole number of bytes", "'lots'"});
  }
  {
    const ScopedEnvironment limit(k_limit_variable, "0");
    expect_input_error([] { read_mesh(k_one_tet); }, k_limit_variable, {"expected a whole number of bytes", "'0'"});
  }
}

TEST(MeshInputFile, DefaultLimitIsTwoGibibytes) {
  EXPECT_EQ(max_mesh_file_bytes, std::uint64_t{2} << 30);
  const ScopedEnvironment limit(k_limit_variable, std::nullopt);
  EXPECT_EQ(read_mesh(k_one_tet).tetrahedra.rows(), 1);
}

TEST(MeshInputFile, OpenFailureGivesTheSystemsReason) {
  const fs::path dir = scratch("mesh_errno");
  write_file(dir / "regular_file", "not a directory\n");
  const fs::path child = dir / "regular_file" / "child.msh";
  expect_input_error([&] { read_mesh(child); }, child.string(), {"cannot open the mesh file", std::strerror(ENOTDIR)});
  const fs::path missing = dir / "missing.msh";
  expect_input_error([&] { read_mesh(missing); }, missing.string(), {"cannot open the mesh file", std::strerror(ENOENT)});
}

TEST(MeshInputFile, UnreadableFileGivesPermissionDenied) {
  if (::geteuid() == 0) GTEST_SKIP() << "running as root: a mode-000 file is still readable (OpenFailureGivesTheSystemsReason covers the errno text)";
  const fs::path file = scratch("mesh_unreadable") / "secret.msh";
  fs::copy_file(k_one_tet, file);
  fs::permissions(file, fs::perms::none);
  expect_input_error([&] { read_mesh(file); }, file.string(), {"cannot open the mesh file", std::strerror(EACCES)});
  fs::permissions(file, fs::perms::owner_all);
}

// ---------------------------------------------------------------------------------------------
// Scenario files.

const char* k_scenario = R"({ "tissues": [ { "name": "block", "mesh": { "file": "sub/one_tet.msh", "unit": "mm" } } ] })";

TEST(ScenarioInputFile, MeshPathsResolveAgainstTheScenarioFilesFolder) {
  const fs::path dir = scratch("scenario_relative");
  fs::create_directories(dir / "case" / "sub");
  fs::copy_file(k_one_tet, dir / "case" / "sub" / "one_tet.msh");
  write_file(dir / "case" / "s.jsonc", k_scenario);
  const fs::path cwd = fs::current_path();
  fs::current_path(dir);  // neither the working directory nor its sub/ holds the mesh
  Scenario s;
  EXPECT_NO_THROW(s = load_scenario(fs::path("case") / "s.jsonc"));
  fs::current_path(cwd);
  ASSERT_EQ(s.tissues.size(), 1u);
  EXPECT_EQ(s.tissues[0].mesh.file, (dir / "case" / "sub" / "one_tet.msh").lexically_normal());
}

TEST(ScenarioInputFile, MeshPathThatIsADirectoryIsNotARegularFile) {
  const fs::path dir = scratch("scenario_mesh_directory");
  fs::create_directories(dir / "sub" / "one_tet.msh");
  write_file(dir / "s.jsonc", k_scenario);
  expect_input_error([&] { load_scenario(dir / "s.jsonc"); }, "s.jsonc:/tissues/0/mesh/file",
                     {"not a regular file", "a directory", (dir / "sub" / "one_tet.msh").string()});
}

TEST(ScenarioInputFile, DirectoryIsNotARegularFile) {
  const fs::path dir = scratch("scenario_directory") / "folder.jsonc";
  fs::create_directories(dir);
  expect_input_error([&] { load_scenario(dir); }, dir.string(), {"not a regular file", "a directory"});
}

TEST(ScenarioInputFile, CharacterDeviceIsNotARegularFile) {
  if (!fs::exists("/dev/zero")) GTEST_SKIP() << "no /dev/zero on this system";
  expect_input_error([] { load_scenario("/dev/zero"); }, "/dev/zero", {"not a regular file", "a character device"});
}

TEST(ScenarioInputFile, FifoIsRejectedWithoutBlocking) {
  const fs::path fifo = scratch("scenario_fifo") / "pipe.jsonc";
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0600), 0) << std::strerror(errno);
  expect_no_hang(fifo, [&] { expect_input_error([&] { load_scenario(fifo); }, fifo.string(), {"not a regular file", "a FIFO"}); });
}

TEST(ScenarioInputFile, FileOverTheLimitNamesTheLimitAndTheVariable) {
  EXPECT_EQ(max_scenario_file_bytes, std::uint64_t{16} << 20);
  const fs::path dir = scratch("scenario_limit");
  fs::create_directories(dir / "sub");
  fs::copy_file(k_one_tet, dir / "sub" / "one_tet.msh");
  const std::string text = std::string(k_scenario) + "\n// padding" + std::string(200, '.') + "\n";
  write_file(dir / "s.jsonc", text);
  {
    const ScopedEnvironment limit(k_limit_variable, "100");
    expect_input_error([&] { load_scenario(dir / "s.jsonc"); }, (dir / "s.jsonc").string(),
                       {std::to_string(text.size()) + " bytes", "above the limit of 100 bytes", k_limit_variable});
  }
  const ScopedEnvironment limit(k_limit_variable, std::to_string(text.size()));
  EXPECT_EQ(load_scenario(dir / "s.jsonc").tissues.size(), 1u);
}

TEST(ScenarioInputFile, OpenFailureGivesTheSystemsReason) {
  const fs::path dir = scratch("scenario_errno");
  write_file(dir / "regular_file", "not a directory\n");
  const fs::path child = dir / "regular_file" / "child.jsonc";
  expect_input_error([&] { load_scenario(child); }, child.string(), {"cannot open the scenario file", std::strerror(ENOTDIR)});
  const fs::path missing = dir / "missing.jsonc";
  expect_input_error([&] { load_scenario(missing); }, missing.string(), {"cannot open the scenario file", std::strerror(ENOENT)});
}

}  // namespace
}  // namespace isoneedle::host
