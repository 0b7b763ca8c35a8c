// Numeric factorization of the system matrices of a scenario's objects (Algorithm 1 line 1, the
// largest share of a CPU step): CHOLMOD supernodal with its OpenMP regions inline (the default,
// CholmodOptions::openmp = false), supernodal with Debian CHOLMOD's OpenMP teams, and simplicial
// LDLᵀ — in one run on one machine, so that the ratios compare.
//
//   bench_factorization scenarios/liver_timing_500.jsonc ... [--steps 3] [--repeats 30] [--out FILE]
//
// Per scenario: `steps` closed-loop steps (so that A is a step's matrix), then per tissue and skin
// object, per configuration: median (and min) of `repeats` numeric factorizations of the same A
// (symbolic analysis once, outside the timing), nnz(L), and the largest relative difference of a
// solve A x = b against the inline supernodal factor (the configurations must agree).
// Writes JSON (--out) and prints a table.
#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "isoneedle/core/error.hpp"
#include "isoneedle/host/cholmod_factorization.hpp"
#include "isoneedle/host/insertion_simulation.hpp"
#include "isoneedle/host/scenario.hpp"
#include "bench_support.hpp"

namespace {

using namespace isoneedle;
using host::CholmodFactorization;
using host::CholmodOptions;
using host::FactorKind;
using bench::Clock;
using bench::ms_since;

struct Options {
  std::vector<std::string> scenarios;
  int steps = 3;
  int repeats = 30;
  std::string out;
};

Options parse(int argc, char** argv) {
  Options o;
  CLI::App app("bench_factorization: CHOLMOD's numeric factorization of the scenarios' tissues", "bench_factorization");
  app.add_option("scenarios", o.scenarios, "scenario files (.jsonc)")->required()->check(CLI::ExistingFile);
  app.add_option("--steps", o.steps, "steps simulated before the matrix is taken")->check(CLI::Range(1, 100000))->capture_default_str();
  app.add_option("--repeats", o.repeats, "timed factorizations per configuration")->check(CLI::Range(1, 100000))->capture_default_str();
  app.add_option("--out", o.out, "JSON output file");
  bench::parse_command_line(app, argc, argv);
  return o;
}

struct Config {
  const char* name;
  CholmodOptions options;
};

struct Timing {
  double median = NAN, min = NAN;  // ms
  double nnz_L = 0;
  int inlined_regions = 0;
  double diff = 0;  ///< max |x − x_ref| / max |x_ref|
};

Timing time_factorization(const SparseMatrix& A, const CholmodOptions& options, int repeats, const VectorX& b,
                          const VectorX* x_ref) {
  CholmodFactorization chol(options);
  chol.analyze(A);
  chol.factorize(A);  // warm-up: workspaces, pool, BLAS
  std::vector<double> ms;
  for (int r = 0; r < repeats; ++r) {
    const auto t0 = Clock::now();
    chol.factorize(A);
    ms.push_back(ms_since(t0));
  }
  const bench::Stat st = bench::stat(ms);
  Timing t;
  t.median = st.median;
  t.min = st.min;
  t.nnz_L = static_cast<double>(chol.factor_nonzeros());
  t.inlined_regions = chol.inlined_parallel_regions();
  if (x_ref) {
    VectorX x(A.rows());
    chol.solve(b, x);
    t.diff = (x - *x_ref).cwiseAbs().maxCoeff() / x_ref->cwiseAbs().maxCoeff();
  }
  return t;
}

int run(const Options& o) {
  const std::vector<Config> configs = {
      {"supernodal_inline", {.kind = FactorKind::supernodal_llt, .openmp = false}},
      {"supernodal_openmp", {.kind = FactorKind::supernodal_llt, .openmp = true}},
      {"simplicial", {.kind = FactorKind::simplicial_ldlt}},
  };
  nlohmann::json out;
  out["repeats"] = o.repeats;
  out["steps"] = o.steps;
  out["blas"] = host::blas_vendor();
  out["cases"] = nlohmann::json::array();
  std::vector<std::string> table;
  double worst_diff = 0;
  for (const std::string& file : o.scenarios) {
    host::InsertionSimulation sim(host::load_scenario(file));
    for (int s = 0; s < o.steps; ++s) sim.step();
    std::vector<const host::SimulatedObject*> objects;
    for (std::size_t i = 0; i < sim.tissue_count(); ++i) objects.push_back(&sim.tissue(i));
    if (sim.skin()) objects.push_back(sim.skin());
    for (const host::SimulatedObject* object : objects) {
      const SparseMatrix& A = object->system_matrix();
      const VectorX b = VectorX::LinSpaced(A.rows(), 1.0, 2.0);
      CholmodFactorization reference({.kind = FactorKind::supernodal_llt});
      reference.factorize(A);
      VectorX x_ref(A.rows());
      reference.solve(b, x_ref);
      nlohmann::json j;
      j["scenario"] = sim.scenario().name;
      j["object"] = object->name();
      j["n"] = A.rows();
      j["nnz_A"] = A.nonZeros();
      std::vector<Timing> t;
      for (const Config& c : configs) {
        t.push_back(time_factorization(A, c.options, o.repeats, b, &x_ref));
        j[c.name] = {{"median_ms", t.back().median},
                     {"min_ms", t.back().min},
                     {"nnz_L", t.back().nnz_L},
                     {"inlined_regions", t.back().inlined_regions},
                     {"max_rel_diff", t.back().diff}};
        worst_diff = std::max(worst_diff, t.back().diff);
      }
      j["openmp_over_inline"] = t[1].median / t[0].median;
      j["simplicial_over_inline"] = t[2].median / t[0].median;
      out["cases"].push_back(j);
      table.push_back(fmt::format("{:<20} {:<7} {:>6} {:>9.3g} {:>8} {:>9.3f} {:>9.3f} {:>9.3f} {:>7.2f} {:>7.2f} {:>8.1e}",
                                  sim.scenario().name, object->name(), A.rows(), t[0].nnz_L, t[0].inlined_regions,
                                  t[0].median, t[1].median, t[2].median, t[1].median / t[0].median,
                                  t[2].median / t[0].median, std::max({t[0].diff, t[1].diff, t[2].diff})));
    }
  }
  out["max_rel_diff"] = worst_diff;
  if (!o.out.empty()) {
    std::ofstream f(o.out);
    if (!f) throw InputError(o.out, "cannot open for writing");
    f << out.dump(2) << "\n";
  }
  std::printf("numeric factorization, median of %d (ms), BLAS %s\n", o.repeats, host::blas_vendor().c_str());
  std::printf("%-20s %-7s %6s %9s %8s %9s %9s %9s %7s %7s %8s\n", "scenario", "object", "n", "nnz(L)", "inlined",
              "inline", "openmp", "simplic", "omp/inl", "smp/inl", "reldiff");
  for (const auto& line : table) std::printf("%s\n", line.c_str());
  return worst_diff <= 1e-10 ? 0 : 1;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    return run(parse(argc, argv));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_factorization: %s\n", e.what());
    return 2;
  }
}
