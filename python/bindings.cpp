// Python bindings of the direct insertion simulation (module `isoneedle`; docs/api.md "Python API").
//
// Results are copied into Python objects (dicts, numpy arrays): nothing returned aliases the
// simulation's memory, so stepping never invalidates an array the caller holds.
#include <pybind11/eigen.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>
#include <pybind11/stl/filesystem.h>

#include <memory>
#include <string>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/backend_factory.hpp"
#include "isoneedle/host/insertion_simulation.hpp"
#include "isoneedle/host/scenario.hpp"
#include "isoneedle/host/version.hpp"

namespace py = pybind11;
using namespace isoneedle;
using host::InsertionSimulation;
using host::Scenario;

namespace {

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

py::dict report_dict(const host::StepReport& r) {
  py::dict d;
  d["step"] = r.step;
  d["time"] = r.time;
  d["tip"] = VectorX(r.tip);
  d["tip_direction"] = VectorX(r.tip_direction);
  d["target"] = VectorX(r.target);
  d["tip_target_distance"] = r.tip_target_distance;
  d["tip_angle"] = r.tip_angle;
  d["mean_von_mises"] = r.mean_von_mises;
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
  py::dict times;
  times["free_motion"] = r.times.free_motion;
  times["collision"] = r.times.collision;
  times["compliance"] = r.times.compliance;
  times["solve"] = r.times.solve;
  times["correction"] = r.times.correction;
  times["total"] = r.times.total();
  d["times_ms"] = times;
  d["events"] = r.events;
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
  return d;
}

std::unique_ptr<InsertionSimulation> make_simulation(const Scenario& scenario, const std::string& backend) {
  host::make_compliance_backend(backend);  // rejects an unknown or unusable backend before building anything
  return std::make_unique<InsertionSimulation>(
      scenario, [backend](const std::string&) { return host::make_compliance_backend(backend); });
}

}  // namespace

PYBIND11_MODULE(isoneedle, m) {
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
  py::register_exception_translator([](std::exception_ptr p) {
    try {
      if (p) std::rethrow_exception(p);
    } catch (const InputError& e) {
      PyErr_SetString(input_error, e.what());
    } catch (const NumericalError& e) {
      PyErr_SetString(numerical_error, e.what());
    } catch (const Error& e) {
      PyErr_SetString(error, e.what());
    }
  });

  py::class_<Scenario>(m, "Scenario", "A loaded and validated scenario (docs/scenario.md)")
      .def_readonly("name", &Scenario::name)
      .def_readonly("duration", &Scenario::duration, "s")
      .def_property_readonly("source", [](const Scenario& s) { return s.source.string(); })
      .def_property_readonly("time_step", [](const Scenario& s) { return s.integration.time_step; }, "s")
      .def_property_readonly("tissue_names",
                             [](const Scenario& s) {
                               std::vector<std::string> names;
                               for (const auto& t : s.tissues) names.push_back(t.name);
                               return names;
                             })
      .def_property_readonly("has_skin", [](const Scenario& s) { return s.skin.has_value(); })
      .def_property_readonly("needle_direction", [](const Scenario& s) { return VectorX(s.needle.direction.normalized()); })
      .def_property_readonly("insertion_depth", [](const Scenario& s) { return s.robot.insertion_depth; }, "m")
      .def_property_readonly("insertion_speed", [](const Scenario& s) { return s.robot.insertion_speed; }, "m/s")
      .def("__repr__", [](const Scenario& s) { return "<isoneedle.Scenario '" + s.name + "'>"; });

  m.def("load_scenario", &host::load_scenario, py::arg("path"),
        "Reads and validates a scenario file (JSON with comments). Raises InputError naming file:/json/path.");
  m.def("parse_scenario", &host::parse_scenario, py::arg("text"), py::arg("name"), py::arg("base_dir"),
        "Same as load_scenario, from text; relative mesh paths resolve against base_dir.");
  m.def("compliance_backend_kinds", &host::compliance_backend_kinds);
  m.def("vulkan_available", [] {
    std::string reason;
    const bool ok = host::vulkan_available(&reason);
    return py::make_tuple(ok, reason);
  }, "(available, reason)");

  py::class_<InsertionSimulation>(m, "InsertionSimulation",
                                  "The direct simulation: needle held by the end effector, tissues, skin")
      .def(py::init(&make_simulation), py::arg("scenario"), py::arg("backend") = "cpu",
           "Builds every object; backend: 'cpu', 'vulkan', 'auto' or 'checked' (one backend per object).")
      .def(
          "step",
          [](InsertionSimulation& sim, bool export_system) {
            host::StepSystem system;
            {
              py::gil_scoped_release release;
              sim.step(export_system ? &system : nullptr);
            }
            py::dict d = report_dict(sim.last_report());
            if (export_system) d["system"] = system_dict(system);
            return d;
          },
          py::arg("export") = false,
          "One time step; returns the StepReport as a dict. export=True adds 'system': object_names, "
          "A and H per object as scipy CSC tuples (data, indices, indptr, shape), W, delta, lambda "
          "(W = sum_n H_n A_n^-1 H_n^T, W lambda = delta).")
      .def("command_end_effector", &InsertionSimulation::command_end_effector, py::arg("translation"),
           py::arg("rotation"),
           "End-effector increment for the next step: translation (m) and rotation vector (rad), "
           "saturated to the robot's rate limits.")
      .def("last_report", [](const InsertionSimulation& sim) { return report_dict(sim.last_report()); })
      .def_property_readonly("time", &InsertionSimulation::time, "s")
      .def_property_readonly("step_count", &InsertionSimulation::step_count)
      .def_property_readonly("scenario", &InsertionSimulation::scenario, py::return_value_policy::copy)
      .def_property_readonly("backend_name", &InsertionSimulation::backend_name)
      .def_property_readonly("tissue_count", &InsertionSimulation::tissue_count)
      .def("needle_positions", [](const InsertionSimulation& sim) { return Positions(sim.needle().state().positions); },
           "Needle node positions, (N, 3), m; node 0 is the base held by the end effector, the last the tip.")
      .def("tissue_positions",
           [](const InsertionSimulation& sim, std::size_t i) {
             if (i >= sim.tissue_count()) throw py::index_error("tissue index out of range");
             return Positions(sim.tissue(i).state().positions);
           },
           py::arg("i"), "Node positions of tissue i, (N, 3), m, world frame.")
      .def("tissue_name",
           [](const InsertionSimulation& sim, std::size_t i) {
             if (i >= sim.tissue_count()) throw py::index_error("tissue index out of range");
             return sim.tissue(i).name();
           },
           py::arg("i"))
      .def("tissue_von_mises",
           [](const InsertionSimulation& sim, std::size_t i) {
             if (i >= sim.tissue_count()) throw py::index_error("tissue index out of range");
             return sim.tissue_von_mises(i);
           },
           py::arg("i"), "von Mises stress per tetrahedron of tissue i, Pa.")
      .def("skin_positions",
           [](const InsertionSimulation& sim) -> py::object {
             if (!sim.skin()) return py::none();
             return py::cast(Positions(sim.skin()->state().positions));
           },
           "Skin node positions, (N, 3), m, or None without skin.")
      .def_property_readonly("skin_punctured", &InsertionSimulation::skin_punctured)
      .def("tissue_punctured", &InsertionSimulation::tissue_punctured, py::arg("i"))
      .def("coupling_points", [](const InsertionSimulation& sim) { return sim.coupling_points(); },
           "Coupling points of all tissues and the skin, (K, 3), m.");
}
