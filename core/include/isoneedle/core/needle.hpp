#pragma once
/// The flexible needle: a straight chain of corotational Timoshenko beams (docs/design.md §3.3).
#include <string>

#include "isoneedle/core/state.hpp"
#include "isoneedle/core/timoshenko_beam.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// Needle geometry and material. Defaults: the paper's 13 edges, E = 200 GPa, ν = 0.3,
/// r = 0.723 mm; length (not given in the paper) 150 mm; steel density 7850 kg/m³.
struct NeedleParameters {
  double length = 0.15;  ///< m (> 0)
  int edges = 13;        ///< number of beam elements (≥ 1)
  BeamSection section{200e9, 0.3, 0.723e-3, 7850.0};
};

/// Throws InputError (where = `where`) unless length > 0 (finite), edges ≥ 1 and the section is valid.
void validate(const NeedleParameters& needle, const std::string& where = "needle");

/// `n_edges by 2` chain connectivity (i, i+1), i = 0..n_edges−1. Throws InputError if n_edges < 1.
Edges chain_edges(int n_edges);

/// Rest state of a straight needle: `edges+1` nodes p_i = base + i·(length/edges)·d̂ (m), d̂ =
/// `direction` normalised (base → tip), node frames all equal to the rotation taking the world x
/// axis to d̂ (minimal rotation; for d̂ = −x a half turn about z), zero velocity (6 per node).
/// Throws InputError for bad parameters or a zero/non-finite direction or non-finite base.
ObjectState straight_needle_state(const Vec3& base, const Vec3& direction, const NeedleParameters& needle);

/// The needle's force model: CorotationalBeams over `chain_edges(needle.edges)` with `rest` as
/// rest shape (e.g. from straight_needle_state).
CorotationalBeams needle_beams(const ObjectState& rest, const NeedleParameters& needle,
                               BeamTangent tangent = BeamTangent::material);

}  // namespace isoneedle
