// Python bindings of the direct insertion simulation (extension `isoneedle._isoneedle`, re-exported
// by the package `isoneedle`; docs/api.md "Python API"), and the study's trial and aggregation
// (run by `python3 -m isoneedle.study` on Dask workers and its client; docs/studies.md).
//
// Results are copied into Python objects (dicts, numpy arrays, the result classes of result_classes.cpp):
// nothing returned aliases the simulation's memory, so stepping never invalidates what the caller holds.
//
// Threads: step() and update() release the GIL. Each InsertionSimulation and ControlLoop object
// has a mutex that every method touching its state holds, so calls on one object from several
// Python threads take turns (different objects still run in parallel). The mutex is only ever
// waited for with the GIL released and the C++ result is copied out before the GIL is taken back
// (no lock-order inversion with the GIL).
#include <fmt/format.h>
#include <pybind11/eigen.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <stdexcept>
#include <string>
#include <utility>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/backend_factory.hpp"
#include "isoneedle/host/blas.hpp"
#include "isoneedle/host/control_loop.hpp"
#include "isoneedle/host/insertion_simulation.hpp"
#include "isoneedle/host/scenario.hpp"
#include "isoneedle/host/study.hpp"
#include "isoneedle/host/version.hpp"
#include "result_classes.hpp"
#include "scenario_object.hpp"

namespace py = pybind11;
using namespace isoneedle;
using host::ControlLoop;
using host::InsertionSimulation;
using host::Scenario;
using isoneedle::python::document_value;
using isoneedle::python::ScenarioObject;
using isoneedle::python::scenario_argument;

namespace {

/// The bound objects: the library's classes with the per-object lock of the bindings and the
/// Scenario (with its document) they were built from.
struct LockedSimulation : InsertionSimulation {
  LockedSimulation(const ScenarioObject& s, host::ComplianceBackendFactory backends)
      : InsertionSimulation(s.scenario, std::move(backends)), scenario_object(s) {}
  ScenarioObject scenario_object;
  std::mutex mutex;
};
/// The control loop is held through a pointer that close() (and a `with` block's end) resets: its
/// simulation, factor-update worker and buffers are released there, not when Python collects the
/// object; every later call raises isoneedle.Error.
struct LockedControlLoop {
  std::unique_ptr<ControlLoop> loop;
  ScenarioObject scenario;
  std::mutex mutex;
};

/// Runs f() (pure C++: no Python object may be touched) with the GIL released and the object's
/// mutex held; returns its result, converted to Python by the caller once the GIL is back.
template <class Object, class F>
auto locked(Object& object, F&& f) {
  py::gil_scoped_release release;
  std::lock_guard<std::mutex> lock(object.mutex);
  return f();
}

/// locked() for a ControlLoop: f(loop), or isoneedle.Error naming `method` once it is closed.
template <class F>
auto with_loop(LockedControlLoop& handle, const char* method, F&& f) {
  return locked(handle, [&] {
    if (!handle.loop)
      throw Error(std::string("ControlLoop.") + method +
                  ": the control loop is closed (its `with` block ended or close() was called); make a new ControlLoop");
    return f(*handle.loop);
  });
}

/// An index into the tissues, checked: IndexError naming the index and the count.
void check_tissue_index(std::size_t i, std::size_t count) {
  if (i >= count)
    throw py::index_error("tissue index " + std::to_string(i) + " out of range: the simulation has " + std::to_string(count) +
                          (count == 1 ? " tissue" : " tissues") + (count ? " (0 to " + std::to_string(count - 1) + ")" : ""));
}

/// A C++ message as Python text: invalid UTF-8 (e.g. bytes quoted from a file) shown as \xNN
/// escapes, never an empty message (PyErr_SetString leaves the exception without a message when its
/// text does not decode).
void set_python_error(PyObject* type, const char* what, const char* fallback) {
  std::string text = what ? what : "";
  if (text.empty()) text = fallback;
  PyObject* message = PyUnicode_DecodeUTF8(text.data(), static_cast<Py_ssize_t>(text.size()), "backslashreplace");
  if (!message) {
    PyErr_Clear();
    message = PyUnicode_FromString(fallback);
  }
  PyErr_SetObject(type, message);
  Py_XDECREF(message);
}

/// A sparse matrix as the (data, indices, indptr, shape) tuple of scipy.sparse.csc_matrix.
py::tuple csc_tuple(const SparseMatrix& matrix) {
  SparseMatrix m = matrix;
  m.makeCompressed();
  const auto nnz = static_cast<py::ssize_t>(m.nonZeros());
  py::array_t<double> data(nnz);
  py::array_t<int> indices(nnz);
  py::array_t<int> indptr(static_cast<py::ssize_t>(m.outerSize() + 1));
  std::copy(m.valuePtr(), m.valuePtr() + nnz, data.mutable_data());
  std::copy(m.innerIndexPtr(), m.innerIndexPtr() + nnz, indices.mutable_data());
  std::copy(m.outerIndexPtr(), m.outerIndexPtr() + m.outerSize() + 1, indptr.mutable_data());
  return py::make_tuple(data, indices, indptr, py::make_tuple(m.rows(), m.cols()));
}

py::dict times_dict(const host::PhaseTimes& t);

py::dict report_dict(const host::StepReport& r) {
  py::dict d;
  d["step"] = r.step;
  d["time"] = r.time;
  d["tip"] = VectorX(r.tip);
  d["tip_direction"] = VectorX(r.tip_direction);
  d["target"] = VectorX(r.target);
  d["tip_target_distance"] = r.tip_target_distance;
  d["tip_angle"] = r.tip_angle;
  d["rcm_distance"] = r.rcm_distance;
  d["mean_von_mises"] = r.mean_von_mises;
  d["mean_von_mises_net"] = r.mean_von_mises_net;
  d["mean_von_mises_reference"] = r.mean_von_mises_reference;
  d["constraint_count"] = static_cast<long>(r.constraint_count);
  d["contact_rows"] = r.contact_rows;
  d["tip_rows"] = r.tip_rows;
  d["shaft_rows"] = r.shaft_rows;
  d["skin_rows"] = r.skin_rows;
  d["solver_status"] = std::string(to_string(r.solution.status));
  d["solver_iterations"] = r.solution.iterations;
  d["solver_residual"] = r.solution.residual;
  d["solver_regularized"] = r.solution.regularized;
  d["degraded"] = r.solution.degraded();
  d["lambda"] = r.solution.lambda;
  d["max_bilateral_violation"] = r.max_bilateral_violation;
  d["insertion_depth"] = r.insertion_depth;
  d["times_ms"] = times_dict(r.times);
  d["factor_age"] = r.factor_age;
  d["cg_iterations"] = r.cg_iterations;
  d["factor_degraded"] = r.factor_degraded;
  d["factor_wait_ms"] = r.factor_wait_ms;
  py::list events;
  for (const StepEvent& e : r.events) events.append(e.text());
  d["events"] = events;
  d["objectives"] = r.objectives;
  d["objective_jacobian"] = r.objective_jacobian;
  d["command"] = VectorX(r.command);
  d["command_computed"] = VectorX(r.command_computed);
  d["command_saturated"] = r.command_saturated;
  return d;
}

py::dict system_dict(const host::StepSystem& s) {
  py::dict d;
  d["object_names"] = s.object_names;
  py::list A, H;
  for (const auto& a : s.A) A.append(csc_tuple(a));
  for (const auto& h : s.H) H.append(csc_tuple(h));
  d["A"] = A;
  d["H"] = H;
  d["W"] = s.W;
  d["delta"] = s.delta;
  d["lambda"] = s.lambda;
  py::list H_O, W_O;
  for (const auto& h : s.H_O) H_O.append(csc_tuple(h));
  for (const auto& w : s.W_O) W_O.append(py::cast(w));
  d["H_O"] = H_O;
  d["W_O"] = W_O;
  return d;
}

py::dict times_dict(const host::PhaseTimes& t) {
  py::dict times;
  times["free_motion"] = t.free_motion;
  times["collision"] = t.collision;
  times["compliance"] = t.compliance;
  times["inverse"] = t.inverse;
  times["solve"] = t.solve;
  times["correction"] = t.correction;
  times["total"] = t.total();
  return times;
}

/// A pose as {"position": (3,) m, "orientation_wxyz": (4,) unit quaternion w, x, y, z}.
py::dict pose_dict(const host::EndEffectorPose& p) {
  py::dict d;
  d["position"] = VectorX(p.position);
  Eigen::Vector4d q(p.orientation.w(), p.orientation.x(), p.orientation.y(), p.orientation.z());
  d["orientation_wxyz"] = VectorX(q);
  return d;
}

py::dict output_dict(const host::ControlOutput& o) {
  py::dict d;
  d["step"] = o.step;
  d["time"] = o.time;
  d["measurement_time"] = o.measurement_time;
  d["command"] = pose_dict(o.command);
  d["increment"] = VectorX(o.increment);
  d["tip"] = VectorX(o.tip);
  d["target"] = VectorX(o.target);
  d["tip_target_distance"] = o.tip_target_distance;
  d["tip_angle"] = o.tip_angle;
  d["solver_status"] = std::string(to_string(o.solver_status));
  d["solver_iterations"] = o.solver_iterations;
  d["solver_residual"] = o.solver_residual;
  d["constraint_count"] = static_cast<long>(o.constraint_count);
  py::dict degraded;
  degraded["solver"] = o.degraded.solver;
  degraded["regularized"] = o.degraded.regularized;
  degraded["command_saturated"] = o.degraded.command_saturated;
  degraded["deadline_overrun"] = o.degraded.deadline_overrun;
  degraded["unsafe"] = o.degraded.unsafe();
  degraded["late"] = o.degraded.late();
  degraded["any"] = o.degraded.any();
  d["degraded"] = degraded;
  d["times_ms"] = times_dict(o.times);
  d["update_ms"] = o.update_ms;
  return d;
}

py::dict timing_dict(const host::TimingStatistics& t) {
  py::dict d;
  d["steps"] = t.steps;
  d["window"] = t.window;
  d["p50_ms"] = t.p50_ms;
  d["p99_ms"] = t.p99_ms;
  d["max_ms"] = t.max_ms;
  d["mean_ms"] = t.mean_ms;
  d["overruns"] = t.overruns;
  d["deadline_ms"] = t.deadline_ms;
  return d;
}

Vec3 vec3_from(const py::object& o, const char* what) {
  const auto v = o.cast<VectorX>();
  if (v.size() != 3) throw InputError(what, "expected 3 values, got " + std::to_string(v.size()));
  return v;
}

std::unique_ptr<LockedControlLoop> make_control_loop(const py::object& scenario, const std::string& backend,
                                               const std::string& method, double deadline_ms,
                                               double workspace_radius, const py::object& workspace_box,
                                               std::size_t timing_window, bool record_system) {
  host::ControlLoopOptions o;
  o.backend = backend;
  o.method = host::control_method_from_string(method, "method");
  o.deadline_ms = deadline_ms;
  o.workspace.max_distance = workspace_radius;
  if (!workspace_box.is_none()) {
    const auto box = workspace_box.cast<std::pair<py::object, py::object>>();
    o.workspace.box_min = vec3_from(box.first, "workspace_box[0]");
    o.workspace.box_max = vec3_from(box.second, "workspace_box[1]");
  }
  o.timing_window = timing_window;
  o.record_system = record_system;
  auto handle = std::make_unique<LockedControlLoop>();
  handle->scenario = scenario_argument(scenario, "ControlLoop: scenario");
  py::gil_scoped_release release;  // the meshes are read and every object built here
  handle->loop = std::make_unique<ControlLoop>(handle->scenario.scenario, o);
  return handle;
}

std::unique_ptr<LockedSimulation> make_simulation(const py::object& scenario, const std::string& backend) {
  const ScenarioObject s = scenario_argument(scenario, "InsertionSimulation: scenario");
  py::gil_scoped_release release;
  host::make_compliance_backend(backend);  // rejects an unknown or unusable backend before building anything
  return std::make_unique<LockedSimulation>(
      s, [backend](const std::string&) { return host::make_compliance_backend(backend); });
}

// ---- studies: the options as a dict --------------------------------------------------------------

/// The series of one trial by name, in the order of TrialSeries (the keys of the "series" dict).
using host::trial_series_members;

/// StudyOptions from a dict with the keys of `isoneedle study`'s options: scenarios (list of
/// paths), methods (list of names), trials, duration, jobs, backend, factor_update (None or
/// sync|async|ahead), no_priority, out_dir, plots, end_steps, alignment_mm, sweep (None or
/// "FIELD=v1,v2,...", host::parse_sweep); missing keys keep the
/// defaults, an unknown one is an InputError.
/// `value` as a T; InputError naming `where` (the option or the key) and the type it had.
template <class T>
T cast_named(const py::handle& value, const std::string& where, const char* expected) {
  try {
    return value.cast<T>();
  } catch (const py::cast_error&) {
    throw InputError(where, std::string("expected ") + expected + ", got " +
                                py::str(py::type::handle_of(value).attr("__name__")).cast<std::string>());
  }
}

host::StudyOptions study_options_from(const py::dict& d) {
  host::StudyOptions o;
  for (const auto& [key_handle, value] : d) {
    const std::string key = py::str(key_handle);
    const std::string where = "study options: " + key;
    if (key == "scenarios") {
      o.scenarios.clear();
      for (const auto& f : cast_named<std::vector<std::string>>(value, where, "a list of paths")) o.scenarios.emplace_back(f);
    } else if (key == "methods") {
      o.methods.clear();
      for (const auto& name : cast_named<std::vector<std::string>>(value, where, "a list of method names"))
        o.methods.push_back(host::control_method_from_string(name, "--methods"));
    } else if (key == "trials") o.trials = cast_named<int>(value, where, "an integer");
    else if (key == "duration") o.duration = cast_named<double>(value, where, "a number (s)");
    else if (key == "jobs") o.jobs = cast_named<int>(value, where, "an integer");
    else if (key == "backend") o.backend = cast_named<std::string>(value, where, "a backend name");
    else if (key == "factor_update") {
      if (!value.is_none())
        o.factor_update = host::factor_update_mode_from_string(cast_named<std::string>(value, where, "sync, async, ahead or None"), "--factor-update");
    } else if (key == "no_priority") o.no_priority = cast_named<bool>(value, where, "True or False");
    else if (key == "out_dir") o.out_dir = cast_named<std::string>(value, where, "a path");
    else if (key == "plots") o.plots = cast_named<bool>(value, where, "True or False");
    else if (key == "end_steps") o.end_steps = cast_named<int>(value, where, "an integer");
    else if (key == "alignment_mm") o.alignment_mm = cast_named<double>(value, where, "a number (mm)");
    else if (key == "sweep") {
      if (!value.is_none()) o.sweep = host::parse_sweep(cast_named<std::string>(value, where, "FIELD=v1,v2,... or None"), "--sweep");
    }
    else throw InputError(where, "unknown study option");
  }
  return o;
}

py::dict trial_dict(const host::StudyTrial& t) {
  py::dict d, series;
  d["scenario"] = t.scenario;
  d["method"] = std::string(host::to_string(t.method));
  d["trial"] = t.trial;
  for (const auto& [name, member] : trial_series_members) series[name] = t.series.*member;
  d["series"] = series;
  d["summary"] = t.summary.status.empty() ? py::none() : py::cast(t.summary);  // a RunSummary; None when the run failed
  d["error"] = t.error;
  d["input_error"] = t.input_error;
  d["interrupted"] = t.interrupted;
  d["vertices"] = static_cast<long>(t.vertices);
  d["organ_entry"] = static_cast<long>(t.organ_entry);
  return d;
}

/// `d[key]` as a T; InputError naming the trial and the key when it is missing or of another type.
template <class T>
T trial_field(const py::dict& d, const char* key, const std::string& where) {
  if (!d.contains(key)) throw InputError(where, std::string("missing key '") + key + "'");
  return cast_named<T>(d[key], where + ": " + key, "the type of run_study_trial's dict (wrong type)");
}

/// A trial from the dict of trial_dict (the `index`-th of the list); a failed one needs only
/// scenario, method, trial and error. Anything else is an InputError naming the trial and the key.
host::StudyTrial trial_from(const py::handle& handle, std::size_t index) {
  const std::string where = "aggregate_study: trials[" + std::to_string(index) + "]";
  if (!py::isinstance<py::dict>(handle))
    throw InputError(where, "expected a dict (of run_study_trial), got " +
                                py::str(py::type::handle_of(handle).attr("__name__")).cast<std::string>());
  const py::dict d = py::reinterpret_borrow<py::dict>(handle);
  host::StudyTrial t;
  t.scenario = trial_field<std::size_t>(d, "scenario", where);
  t.method = host::control_method_from_string(trial_field<std::string>(d, "method", where), where + ": method");
  t.trial = trial_field<int>(d, "trial", where);
  if (d.contains("error")) t.error = trial_field<std::string>(d, "error", where);
  if (d.contains("vertices")) t.vertices = trial_field<long>(d, "vertices", where);
  if (d.contains("organ_entry")) t.organ_entry = trial_field<long>(d, "organ_entry", where);
  if (d.contains("series")) {
    const auto series = trial_field<py::dict>(d, "series", where);
    for (const auto& [name, member] : trial_series_members)
      t.series.*member = trial_field<std::vector<double>>(series, name, where + ": series");
  }
  if (t.error.empty() && t.series.time.empty())
    throw InputError(where, "trial " + std::to_string(t.trial) + " has neither steps nor an error");
  return t;
}

/// Scenario (scenario_object.cpp), scenario loading and the backends.
void bind_scenarios(py::module_& m) {
  isoneedle::python::bind_scenario(m);
  m.def("compliance_backend_kinds", &host::compliance_backend_kinds);
  m.def("vulkan_available", [] {
    std::string reason;
    const bool ok = host::vulkan_available(&reason);
    return py::make_tuple(ok, reason);
  }, "(available, reason)");
}

/// InsertionSimulation: the direct simulation.
void bind_simulation(py::module_& m) {
  py::class_<LockedSimulation>(m, "InsertionSimulation",
                               "The direct simulation: needle held by the end effector, tissues, skin. Calls from "
                               "several threads on one object take turns.")
      .def(py::init(&make_simulation), py::arg("scenario"), py::arg("backend") = "cpu",
           "scenario: a Scenario or a path. Builds every object (the meshes are read here); backend: 'cpu', "
           "'vulkan', 'auto' or 'checked' (one backend per object).")
      .def(
          "step",
          [](LockedSimulation& sim, bool export_system) {
            host::StepSystem system;
            // The report copied under the lock: another thread may step as soon as it is released.
            const host::StepReport report = locked(sim, [&] { return sim.step(export_system ? &system : nullptr); });
            py::dict d = report_dict(report);
            if (export_system) d["system"] = system_dict(system);
            return d;
          },
          py::arg("export") = false,
          "One time step; returns the StepReport as a dict. export=True adds 'system': object_names, "
          "A and H per object as scipy CSC tuples (data, indices, indptr, shape), W, delta, lambda "
          "(W = sum_n H_n A_n^-1 H_n^T, W lambda = delta).")
      .def("command_end_effector",
           [](LockedSimulation& sim, const Vec3& translation, const Vec3& rotation) {
             locked(sim, [&] { sim.command_end_effector(translation, rotation); });
           },
           py::arg("translation"), py::arg("rotation"),
           "End-effector increment for the next step: translation (m) and rotation vector (rad), "
           "saturated to the robot's rate limits.")
      .def("last_report",
           [](LockedSimulation& sim) { return report_dict(locked(sim, [&] { return sim.last_report(); })); })
      .def("last_record",
           [](LockedSimulation& sim) { return locked(sim, [&] { return host::StepRecord::from(sim.last_report()); }); },
           "The last step as its row of steps.csv (StepRecord).")
      .def("__repr__",
           [](LockedSimulation& sim) {
             return locked(sim, [&] {
               return fmt::format("<isoneedle.InsertionSimulation '{}': {} tissues{}, step {}, t = {:.4f} s, backend {}>",
                                  sim.scenario().name, sim.tissue_count(), sim.skin() ? " and a skin" : "", sim.step_count(),
                                  sim.time(), sim.backend_name());
             });
           })
      .def_property_readonly("time", [](LockedSimulation& sim) { return locked(sim, [&] { return sim.time(); }); }, "s")
      .def_property_readonly("step_count", [](LockedSimulation& sim) { return locked(sim, [&] { return sim.step_count(); }); })
      .def_property_readonly("scenario", [](const LockedSimulation& sim) { return sim.scenario_object; },  // fixed at construction
                             "The Scenario it was built from.")
      .def_property_readonly("backend_name", [](LockedSimulation& sim) { return locked(sim, [&] { return sim.backend_name(); }); })
      .def_property_readonly("tissue_count", &InsertionSimulation::tissue_count)  // fixed at construction
      .def("needle_positions",
           [](LockedSimulation& sim) { return locked(sim, [&] { return Positions(sim.needle().state().positions); }); },
           "Needle node positions, (N, 3), m; node 0 is the base held by the end effector, the last the tip.")
      .def("tissue_positions",
           [](LockedSimulation& sim, std::size_t i) {
             check_tissue_index(i, sim.tissue_count());
             return locked(sim, [&] { return Positions(sim.tissue(i).state().positions); });
           },
           py::arg("i"), "Node positions of tissue i, (N, 3), m, world frame. IndexError for i out of range.")
      .def("tissue_name",
           [](LockedSimulation& sim, std::size_t i) {
             check_tissue_index(i, sim.tissue_count());
             return sim.tissue(i).name();  // fixed at construction
           },
           py::arg("i"))
      .def("tissue_von_mises",
           [](LockedSimulation& sim, std::size_t i) {
             check_tissue_index(i, sim.tissue_count());
             return locked(sim, [&] { return VectorX(sim.tissue_von_mises(i)); });
           },
           py::arg("i"), "von Mises stress per tetrahedron of tissue i, Pa.")
      .def("skin_positions",
           [](LockedSimulation& sim) -> py::object {
             if (!sim.skin()) return py::none();
             return py::cast(locked(sim, [&] { return Positions(sim.skin()->state().positions); }));
           },
           "Skin node positions, (N, 3), m, or None without skin.")
      .def_property_readonly("skin_punctured", [](LockedSimulation& sim) { return locked(sim, [&] { return sim.skin_punctured(); }); })
      .def("tissue_punctured",
           [](LockedSimulation& sim, std::size_t i) {
             check_tissue_index(i, sim.tissue_count());
             return locked(sim, [&] { return sim.tissue_punctured(i); });
           },
           py::arg("i"), "Whether the needle has punctured tissue i. IndexError for i out of range.")
      .def("coupling_points", [](LockedSimulation& sim) { return locked(sim, [&] { return sim.coupling_points(); }); },
           "Coupling points of all tissues and the skin, (K, 3), m.");

}

/// ControlLoop: the embedding facade.
void bind_control_loop(py::module_& m) {
  py::class_<LockedControlLoop>(m, "ControlLoop",
                                "The embedding facade: one update() per control period (docs/api.md, 'Control loop'). "
                                "Calls from several threads on one object take turns. A context manager: the end of "
                                "a `with` block (or close()) releases the simulation and its worker threads at once; "
                                "any later call raises isoneedle.Error.")
      .def(py::init(&make_control_loop), py::arg("scenario"), py::arg("backend") = "cpu", py::arg("method") = "iso",
           py::arg("deadline_ms") = 20.0, py::arg("workspace_radius") = 0.25, py::arg("workspace_box") = py::none(),
           py::arg("timing_window") = 3000, py::arg("record_system") = false,
           "scenario: a Scenario or a path. method: iso, virtual, linearized, reprojection or none. workspace_radius (m) "
           "around the initial EE position; workspace_box: (min, max) world corners, m. record_system: keep the "
           "step's matrices for system() (allocates every update).")
      .def(
          "update",
          [](LockedControlLoop& handle, double time, const py::object& ee_position, const py::object& ee_orientation_wxyz,
             const py::object& target) {
            // Python values converted with the GIL held; the rest (the last command for a missing pose
            // part, the update, the copy of its output) under the object's lock.
            host::Measurement m;
            m.time = time;
            std::optional<Vec3> position;
            std::optional<Quat> orientation;
            if (!ee_position.is_none()) position = vec3_from(ee_position, "measurement.end_effector.position");
            if (!ee_orientation_wxyz.is_none()) {
              const auto q = ee_orientation_wxyz.cast<VectorX>();
              if (q.size() != 4) throw InputError("measurement.end_effector.orientation", "expected 4 values w, x, y, z");
              orientation = Quat(q[0], q[1], q[2], q[3]);
            }
            if (!target.is_none()) m.target = vec3_from(target, "measurement.target");
            const host::ControlOutput output = with_loop(handle, "update()", [&](ControlLoop& loop) {
              if (position || orientation) {
                host::EndEffectorPose p = loop.last_output().command;
                if (position) p.position = *position;
                if (orientation) p.orientation = *orientation;
                m.end_effector = p;
              }
              return loop.update(m);
            });
            return output_dict(output);
          },
          py::arg("time"), py::arg("ee_position") = py::none(), py::arg("ee_orientation_wxyz") = py::none(),
          py::arg("target") = py::none(),
          "One control period. time: s, strictly increasing. ee_position (m) / ee_orientation_wxyz: the measured "
          "EE pose (a missing part is taken from the last command). target: a measured target position (m). "
          "Returns the output dict: command {position, orientation_wxyz}, increment, tip, target, "
          "tip_target_distance, tip_angle, solver_status, degraded {...}, times_ms, update_ms. "
          "Raises InputError, with nothing changed, for an invalid measurement.")
      .def("__repr__",
           [](LockedControlLoop& handle) {
             return locked(handle, [&] {
               if (!handle.loop) return fmt::format("<isoneedle.ControlLoop '{}': closed>", handle.scenario.scenario.name);
               const host::InsertionSimulation& sim = handle.loop->simulation();
               return fmt::format("<isoneedle.ControlLoop '{}': method {}, step {}, t = {:.4f} s>", sim.scenario().name,
                                  host::to_string(sim.scenario().control.method), sim.step_count(), sim.time());
             });
           })
      .def("close", [](LockedControlLoop& handle) { locked(handle, [&] { handle.loop.reset(); }); },
           "Releases the simulation, its factor-update worker and its buffers now; any later call but close() and "
           "closed raises isoneedle.Error. Closing twice is allowed.")
      .def_property_readonly("closed", [](LockedControlLoop& handle) { return locked(handle, [&] { return !handle.loop; }); })
      .def("__enter__", [](const py::object& self) { return self; })
      .def(
          "__exit__",
          [](LockedControlLoop& handle, const py::object&, const py::object&, const py::object&) {
            locked(handle, [&] { handle.loop.reset(); });  // returns None: an exception of the block goes on
          },
          py::arg("exc_type"), py::arg("exc_value"), py::arg("traceback"), "close(); the block's exception, if any, propagates.")
      .def_property_readonly("scenario", [](const LockedControlLoop& handle) { return handle.scenario; },
                             "The Scenario it was built from (its control.method as given; the loop steers with `method`).")
      .def("timing",
           [](LockedControlLoop& handle) { return timing_dict(with_loop(handle, "timing()", [](ControlLoop& l) { return l.timing(); })); },
           "{steps, window, p50_ms, p99_ms, max_ms, mean_ms, overruns, deadline_ms}")
      .def("last_output",
           [](LockedControlLoop& handle) {
             return output_dict(with_loop(handle, "last_output()", [](ControlLoop& l) { return l.last_output(); }));
           })
      .def("last_report",
           [](LockedControlLoop& handle) {
             return report_dict(with_loop(handle, "last_report()", [](ControlLoop& l) { return l.last_report(); }));
           },
           "The StepReport dict, with objectives and objective_jacobian (#objectives, 6).")
      .def("last_record",
           [](LockedControlLoop& handle) {
             return with_loop(handle, "last_record()", [](ControlLoop& l) { return host::StepRecord::from(l.last_report()); });
           },
           "The last step as its row of steps.csv (StepRecord).")
      .def("system",
           [](LockedControlLoop& handle) {
             return system_dict(with_loop(handle, "system()", [](ControlLoop& l) {
               if (!l.options().record_system)
                 throw Error("ControlLoop.system(): the step's matrices are kept only when the loop is made with "
                             "record_system=True (ControlLoop(scenario, ..., record_system=True)); this one was made "
                             "without it");
               if (l.last_output().step == 0) throw Error("ControlLoop.system(): no update has run yet (call update() first)");
               return l.last_system();
             }));
           },
           "The last step's matrices: A, H, H_O (CSC tuples), W, W_O, delta, lambda. isoneedle.Error unless the loop "
           "was made with record_system=True and an update has run.")
      .def_property_readonly("initial_end_effector_position",
                             [](LockedControlLoop& handle) {
                               return VectorX(with_loop(handle, "initial_end_effector_position",
                                                        [](ControlLoop& l) { return l.initial_end_effector_position(); }));
                             })
      .def_property_readonly("time_step", [](const LockedControlLoop& handle) { return handle.scenario.scenario.integration.time_step; })
      .def("needle_positions",
           [](LockedControlLoop& handle) {
             return with_loop(handle, "needle_positions()",
                              [](ControlLoop& l) { return Positions(l.simulation().needle().state().positions); });
           })
      .def("tissue_positions",
           [](LockedControlLoop& handle, std::size_t i) {
             return with_loop(handle, "tissue_positions()", [&](ControlLoop& l) {
               check_tissue_index(i, l.simulation().tissue_count());  // a py::index_error: pure C++ until translated
               return Positions(l.simulation().tissue(i).state().positions);
             });
           },
           py::arg("i"), "Node positions of tissue i, (N, 3), m. IndexError for i out of range.");
}

/// The study's pieces (docs/studies.md).
void bind_study(py::module_& m) {
  m.def(
      "load_study",
      [](const py::dict& options) {
        const host::StudyOptions o = study_options_from(options);
        std::vector<std::string> names;
        {
          py::gil_scoped_release release;
          for (const Scenario& s : host::load_study_scenarios(o)) names.push_back(s.name);
        }
        return names;
      },
      py::arg("options"),
      "Checks a study's options (a dict: scenarios, methods, trials, duration, backend, factor_update, "
      "no_priority, out_dir, plots, end_steps, alignment_mm, jobs) and loads its scenarios, as "
      "`isoneedle study` does before any run; returns the scenario names. Raises InputError.");
  m.def(
      "study_trial_folder",
      [](const std::string& root, const std::string& scenario, const std::string& method, int trial) {
        return host::study_trial_folder(root, scenario, host::control_method_from_string(method, "method"), trial).string();
      },
      py::arg("root"), py::arg("scenario"), py::arg("method"), py::arg("trial"),
      "root/runs/<scenario>/<method>/trial_<k>; InputError unless scenario is one plain path component "
      "and the folder stays inside root.");
  m.def(
      "run_study_trial",
      [](const py::dict& options, std::size_t scenario, const std::string& method, int trial, const std::string& out_root,
         int parallel_runs) {
        host::StudyOptions o = study_options_from(options);
        if (scenario >= o.scenarios.size())
          throw py::index_error("scenario index " + std::to_string(scenario) + " out of range: the study has " +
                                std::to_string(o.scenarios.size()) + " scenarios");
        if (parallel_runs < 1) throw InputError("parallel_runs", "expected at least 1");
        const host::ControlMethod m = host::control_method_from_string(method, "method");
        if (trial < 0 || trial >= o.trials)
          throw InputError("trial", "expected 0 to " + std::to_string(o.trials - 1) + ", got " + std::to_string(trial));
        o.scenarios = {o.scenarios[scenario]};  // this trial's scenario alone, loaded and checked as in the study
        o.methods = {m};
        host::StudyTrial t;
        {
          py::gil_scoped_release release;
          // Runs sharing the cores: OpenBLAS single-threaded, as in run_study (kept: a worker
          // process runs trials only).
          if (parallel_runs > 1) host::set_blas_threads(1);
          const std::vector<Scenario> loaded = host::load_study_scenarios(o);
          t = host::run_study_trial(loaded.front(), scenario, m, trial, o, out_root, parallel_runs);
        }
        return trial_dict(t);
      },
      py::arg("options"), py::arg("scenario"), py::arg("method"), py::arg("trial"), py::arg("out_root"),
      py::arg("parallel_runs") = 1,
      "Runs trial `trial` of the study's scenario number `scenario` with `method`, writing "
      "out_root/runs/<scenario>/<method>/trial_<k>/{steps.csv, summary.json}; releases the GIL. "
      "Returns {scenario, method, trial, series {time, distance_mm, angle, rcm_mm, stress, mm, inv, fe, "
      "constraints}, summary (a RunSummary; None for a failed run), error, input_error, interrupted, vertices, "
      "organ_entry}; a failed run has a non-empty error (nothing is raised for it). Raises InputError for bad options.");
  m.def(
      "aggregate_study",
      [](const py::dict& options, const py::list& trials, int jobs, const py::object& extra) {
        const host::StudyOptions o = study_options_from(options);
        std::vector<host::StudyTrial> all;
        for (std::size_t i = 0; i < trials.size(); ++i) all.push_back(trial_from(trials[i], i));
        const nlohmann::json more = document_value(extra, "aggregate_study: extra");
        host::StudySummary summary;
        {
          py::gil_scoped_release release;
          const std::vector<Scenario> scenarios = host::load_study_scenarios(o);
          summary = host::aggregate_study(o, scenarios, all, jobs, more);
        }
        return summary;
      },
      py::arg("options"), py::arg("trials"), py::arg("jobs"), py::arg("extra") = py::none(),
      "Writes the study's aggregates into options['out_dir'] (<scenario>_<method>.csv, summary.json, the "
      "figures with plots) from every trial exactly once (dicts of run_study_trial; a failed one needs "
      "scenario, method, trial and error), as `isoneedle study` does; returns the StudySummary. extra: a dict "
      "whose keys are added to the summary (StudySummary.extra), none of the summary's own.");
}

}  // namespace

PYBIND11_MODULE(_isoneedle, m) {
  m.doc() = "isoneedle: real-time flexible needle insertion by FE simulation (direct simulation API)";
  m.attr("__version__") = host::version();

  // Typed errors: isoneedle.Error (a RuntimeError), InputError (also a ValueError), NumericalError.
  // Plain PyObject* kept for the life of the process (no destructor runs after finalisation).
  static PyObject* error = PyErr_NewException("isoneedle.Error", PyExc_RuntimeError, nullptr);
  static PyObject* input_error = [] {
    PyObject* bases = PyTuple_Pack(2, error, PyExc_ValueError);
    PyObject* type = PyErr_NewException("isoneedle.InputError", bases, nullptr);
    Py_XDECREF(bases);
    return type;
  }();
  static PyObject* numerical_error = PyErr_NewException("isoneedle.NumericalError", error, nullptr);
  if (!error || !input_error || !numerical_error) throw py::error_already_set();
  m.attr("Error") = py::handle(error);
  m.attr("InputError") = py::handle(input_error);
  m.attr("NumericalError") = py::handle(numerical_error);
  // Every C++ exception becomes a Python one with a valid, non-empty message (set_python_error);
  // pybind11's own (py::index_error, error_already_set, ...) go on to pybind11's translator.
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const py::builtin_exception&) {
      throw;
    } catch (const py::error_already_set&) {
      throw;
    } catch (const InputError& e) {
      set_python_error(input_error, e.what(), "invalid input");
    } catch (const NumericalError& e) {
      set_python_error(numerical_error, e.what(), "numerical failure");
    } catch (const Error& e) {
      set_python_error(error, e.what(), "isoneedle error");
    } catch (const std::out_of_range& e) {
      set_python_error(PyExc_IndexError, e.what(), "index out of range");
    } catch (const std::invalid_argument& e) {
      set_python_error(PyExc_ValueError, e.what(), "invalid argument");
    } catch (const std::bad_alloc&) {
      PyErr_SetString(PyExc_MemoryError, "out of memory");
    } catch (const std::exception& e) {
      set_python_error(PyExc_RuntimeError, e.what(), "C++ exception without a message");
    }
  });

  isoneedle::python::bind_results(m);  // first: the functions below return these classes
  bind_scenarios(m);
  bind_simulation(m);
  bind_control_loop(m);
  bind_study(m);
}
