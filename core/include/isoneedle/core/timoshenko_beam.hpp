#pragma once
/// Needle force model: corotational 3-D Timoshenko beams with shear (docs/design.md §3.3), 6 DOFs per
/// node (translation, then world-frame rotation vector). Formulas, conventions and references:
/// docs/mechanics/beam.md.
#include <array>
#include <string>
#include <vector>

#include "isoneedle/core/force_field.hpp"
#include "isoneedle/core/state.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// Solid circular cross-section of an isotropic linear-elastic beam.
/// Derived properties: A = πr², I = πr⁴/4 (both bending axes), J = 2I, G = E/(2(1+ν)),
/// shear area κA with Cowper's κ = 6(1+ν)/(7+6ν) (Cowper 1966, solid circle).
struct BeamSection {
  double young_modulus;  ///< E, Pa (> 0)
  double poisson_ratio;  ///< ν, dimensionless (−1 < ν < 0.5)
  double radius;         ///< r, m (> 0)
  double density;        ///< ρ, kg/m³ (> 0)

  double area() const;                  ///< A = πr², m²
  double second_moment() const;         ///< I = πr⁴/4, m⁴
  double polar_moment() const;          ///< J = 2I = πr⁴/2, m⁴
  double shear_modulus() const;         ///< G = E/(2(1+ν)), Pa
  double shear_coefficient() const;     ///< Cowper κ = 6(1+ν)/(7+6ν), dimensionless
};

/// Throws InputError (where = `where`) unless E > 0, −1 < ν < 0.5, r > 0, ρ > 0, all finite.
void validate(const BeamSection& section, const std::string& where = "beam section");

/// Linear 12×12 stiffness (N/m, N, N·m/rad) of a straight 3-D Timoshenko beam element of length
/// `length` (m) in its local frame (x along the axis), DOF order
/// [u₁ v₁ w₁ θx₁ θy₁ θz₁ u₂ v₂ w₂ θx₂ θy₂ θz₂] (θz = dv/dx, θy = −dw/dx for slender beams).
/// Axial EA/L, torsion GJ/L, bending in each plane with the shear parameter
/// Φ = 12EI/(κGA L²): EI/((1+Φ)L³)·[12, ±6L, −12, ±6L; (4+Φ)L², ∓6L, (2−Φ)L²; …]
/// (Przemieniecki 1968, §5.6; Cook et al. 2002). Exact at the nodes for end loads.
/// Throws InputError if `length` ≤ 0 or not finite, or the section is invalid.
Eigen::Matrix<double, 12, 12> timoshenko_local_stiffness(double length, const BeamSection& section);

/// Which tangent `CorotationalBeams::add_stiffness` assembles.
enum class BeamTangent {
  /// K_m = Bᵀ K_r B: the material part of the corotational tangent (geometric terms dropped).
  /// Symmetric positive semi-definite (6 rigid modes per connected chain), exact at the rest
  /// state and at zero internal force. The default, used by the time integrator.
  material,
  /// The exact derivative −∂f/∂d w.r.t. translations and world-frame rotation-vector increments:
  /// K_m plus the geometric part Σ_k (K_r ū)_k ∂B_k/∂d. NOT symmetric in general: world-frame
  /// spin increments are not the differentials of coordinates, so −∂f/∂d is not a Hessian away
  /// from zero nodal moments. Meant for Newton static solves with an unsymmetric factorization.
  consistent,
};

/// Corotational 3-D Timoshenko beams over an edge list (Crisfield 1990; Battini & Pacoste 2002).
///
/// Per element e = (a, b), with node rotations R_a, R_b (from the state quaternions) and the
/// constant rest offsets O_k = R_k,0ᵀ E₀ (E₀ the rest element frame, x along the rest chord), the
/// nodal element triads are R̃_k = R_k O_k (equal to E₀ at rest). Corotated frame
/// R_r = [r₁ r₂ r₃]: r₁ = (x_b − x_a)/ℓ, q = ½(R̃_a + R̃_b)e₂, r₃ = r₁×q/|r₁×q|, r₂ = r₃×r₁.
/// Local deformations ū = [ℓ − ℓ₀, θ̄_a, θ̄_b] (7), θ̄_k = log(R_rᵀ R̃_k); energy
/// E_e = ½ ūᵀ K_r ū with K_r the 7×7 restriction of `timoshenko_local_stiffness` to
/// (u₂, θ₁, θ₂); force f_e = −Bᵀ K_r ū with B = ∂ū/∂d the exact derivative w.r.t. the 12 DOF
/// increments d = [δx_a, δθ_a, δx_b, δθ_b] (world rotation vectors, q ← exp(δθ)q), so f is exactly
/// −∂E/∂x along `apply_increment`.
/// DOF numbering: node i owns 6i..6i+5 (translation, then rotation), see ObjectState.
class CorotationalBeams final : public ForceField {
public:
  using Mat12 = Eigen::Matrix<double, 12, 12>;
  using Mat7 = Eigen::Matrix<double, 7, 7>;

  /// `rest_positions`: `#N by 3` rest node positions, m. `rest_orientations`: `#N` rest node frames
  /// (normalised here). `edges`: `#E by 2` 0-based node pairs. A rest shape that is not straight
  /// or whose node frames are not aligned with the chords is stress-free (offsets O_k).
  /// Throws InputError naming "element e" for an index out of range, a repeated node or a rest
  /// length ≤ 1e-12 m; "node i" for a non-finite position or a zero quaternion; and for a bad
  /// section or mismatched sizes.
  CorotationalBeams(const Positions& rest_positions, const std::vector<Quat>& rest_orientations,
                    const Edges& edges, const BeamSection& section,
                    BeamTangent tangent = BeamTangent::material);
  /// Same, rest shape from a 6-DOF state (`rest.orientations` must be non-empty).
  CorotationalBeams(const ObjectState& rest, const Edges& edges, const BeamSection& section,
                    BeamTangent tangent = BeamTangent::material);

  /// E = Σ_e ½ ū_eᵀ K_r,e ū_e, J.
  double potential_energy(const ObjectState& state) const override;
  /// f += −Σ_e B_eᵀ K_r,e ū_e (N, N·m), `f` has 6·#N entries.
  void add_force(const ObjectState& state, Eigen::Ref<VectorX> f) const override;
  /// Appends scale·K: 144 triplets per element in topology-only order (element, then row DOF
  /// 0..11, then column DOF 0..11 of [node a, node b]). K per `tangent()`. Never allocates once
  /// `K` has the capacity (#E·144 more entries).
  void add_stiffness(const ObjectState& state, double scale, Triplets& K) const override;
  /// m += per element end: ρAℓ₀/2 on each translation DOF, and ρAℓ₀³/78 + ρJℓ₀/2 on each rotation
  /// DOF (HRZ bending-rotation lumping, Hinton–Rock–Zienkiewicz 1976 / Cook et al. 2002, plus the
  /// torsional rotary inertia of the half element; isotropic because world-frame DOFs need a
  /// frame-independent diagonal). kg and kg·m².
  void add_lumped_mass(Eigen::Ref<VectorX> m) const override;

  /// Local deformations ū_e = [ℓ−ℓ₀ (m), θ̄_a, θ̄_b (rad)] of element `e` at `state`.
  Eigen::Matrix<double, 7, 1> local_deformation(const ObjectState& state, Index e) const;
  /// Local forces K_r ū_e = [N (N), M_a (N·m, corotated frame), M_b] of element `e`.
  Eigen::Matrix<double, 7, 1> local_forces(const ObjectState& state, Index e) const;
  /// The 12×12 element tangent (per `tangent`) of element `e` at `state`, DOF order [a, b].
  Mat12 element_tangent(const ObjectState& state, Index e, BeamTangent tangent) const;

  BeamTangent tangent() const { return m_tangent; }
  void set_tangent(BeamTangent tangent) { m_tangent = tangent; }
  const BeamSection& section() const { return m_section; }
  Index node_count() const { return m_node_count; }
  Index element_count() const { return m_edges.rows(); }
  const Edges& edges() const { return m_edges; }
  /// Rest chord length ℓ₀ of element `e`, m.
  double rest_length(Index e) const { return m_rest_length[static_cast<std::size_t>(e)]; }
  /// Reduced local stiffness K_r (7×7) of element `e`, order [u₂, θx₁, θy₁, θz₁, θx₂, θy₂, θz₂].
  const Mat7& reduced_stiffness(Index e) const { return m_reduced_stiffness[static_cast<std::size_t>(e)]; }

private:
  struct Kinematics;
  void element_kinematics(const ObjectState& state, Index e, Kinematics& k, bool need_b) const;
  void check_state(const ObjectState& state) const;

  Index m_node_count = 0;
  Edges m_edges;
  BeamSection m_section;
  BeamTangent m_tangent;
  std::vector<double> m_rest_length;            ///< ℓ₀ per element, m
  std::vector<Mat7> m_reduced_stiffness;         ///< K_r per element
  std::vector<std::array<Quat, 2>> m_offsets;    ///< O_a, O_b per element
};

}  // namespace isoneedle
