#pragma once
/// Skin force model: corotational constant-strain triangles (CST) with a thickness, an isotropic
/// plane-stress Hooke law and a per-triangle rotation from the polar decomposition of the 3×2
/// deformation gradient (docs/design.md §3.2; paper §IV: E = 20 kPa, ν = 0.3, 1836 triangles).
/// Formulas, sign conventions, choices and references: docs/mechanics/membrane.md.
#include <string>
#include <vector>

#include "isoneedle/core/force_field.hpp"
#include "isoneedle/core/state.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// Isotropic linear-elastic material of a membrane (skin) in plane stress.
struct MembraneMaterial {
  double young_modulus;  ///< E, Pa (> 0)
  double poisson_ratio;  ///< ν, dimensionless (−1 < ν < 0.5)
  double thickness;      ///< t, m (> 0)
  double density;        ///< ρ, kg/m³ (> 0)
};

/// Throws InputError (where = `where`) unless E > 0, −1 < ν < 0.5, t > 0, ρ > 0, all finite.
void validate(const MembraneMaterial& material, const std::string& where = "membrane material");

/// Which tangent `CorotationalMembrane::add_stiffness` assembles.
enum class MembraneTangent {
  /// K_e ≈ R K₀ Rᵀ lifted to 9×9 (Müller & Gross 2004; Etzmuss et al. 2003): symmetric positive
  /// semi-definite, ignores ∂R/∂x (hence no tension/geometric stiffness: a flat membrane has zero
  /// out-of-plane stiffness). The default used by the simulation.
  corotational,
  /// The exact Hessian ∂²E/∂x² of the corotated energy, including the ∂R/∂x terms (in-plane spin
  /// and out-of-plane tilt of R). Symmetric; indefinite under compression.
  exact,
};

/// 3×2 matrix: a membrane deformation gradient or a rotation with orthonormal columns.
using Mat32 = Eigen::Matrix<double, 3, 2>;

/// Polar decomposition of a 3×2 deformation gradient F = R S: R (3×2, RᵀR = I) and S (2×2,
/// symmetric positive semi-definite), so R = F (FᵀF)^{-1/2} when rank F = 2.
/// Computed without forming FᵀF: Gram–Schmidt F = Q T (Q 3×2 orthonormal, T upper triangular with
/// T₀₀, T₁₁ ≥ 0), then the closed-form 2×2 polar factor of T, the rotation by
/// θ = atan2(−T₀₁, T₀₀ + T₁₁); R = Q R(θ), S = R(θ)ᵀ T. For rank F < 2 (collapsed triangle) R is
/// one valid orthonormal completion (never NaN) and S = RᵀF is still the unique (FᵀF)^{1/2}.
void membrane_polar_decomposition(const Mat32& F, Mat32& R, Eigen::Matrix2d& S);

/// Corotational CST membrane (Felippa, "Introduction to FEM", ch. 15 (CST); Müller & Gross 2004;
/// Etzmuss, Keckeisen & Straßer 2003).
///
/// Per triangle f with nodes (0,1,2): a rest 2-D frame P_f = [e₁ e₂] (3×2, e₁ along X₁−X₀,
/// e₂ = n × e₁), rest 2-D coordinates X̄_a = P_fᵀ(X_a − X₀), D_m = [X̄₁−X̄₀, X̄₂−X̄₀] (2×2),
/// area A = ½ det D_m; current D_s = [x₁−x₀, x₂−x₀] (3×2), F = D_s D_m⁻¹ (3×2), F = R S (polar).
/// Corotated displacement ū_a = Rᵀ(x_a − x₀) − (X̄_a − X̄₀) (2 per node, 6-vector), so that its
/// displacement gradient is S − I and its small strain ε = (S₀₀−1, S₁₁−1, 2S₀₁) (engineering
/// shear). Energy E_f = ½ ūᵀ K₀ ū = ½ t A εᵀ C ε with K₀ = t A Bᵀ C B (6×6, the linear CST
/// stiffness) and C = E/(1−ν²) [[1,ν,0],[ν,1,0],[0,0,(1−ν)/2]] (plane stress).
/// Force f_a = −R (K₀ ū)_a = −t A R σ ∇N_a with σ = C ε; it is the exact gradient −∂E/∂x because
/// σ commutes with S (isotropy) so the ∂R/∂x contribution vanishes.
/// The state must have 3 DOFs per node (no orientations). DOF numbering: node i owns 3i..3i+2.
class CorotationalMembrane final : public ForceField {
public:
  using Mat6 = Eigen::Matrix<double, 6, 6>;
  using Mat9 = Eigen::Matrix<double, 9, 9>;

  /// `rest_positions`: `#V by 3` rest node positions, m (any triangle mesh in 3-D, not necessarily
  /// planar). `triangles`: `#F by 3`, 0-based node indices (orientation only fixes the sign of the
  /// rest normal). Throws InputError naming "triangle f" for an index out of range or a degenerate
  /// rest triangle (2A ≤ 1e-12·ℓ², ℓ its longest edge), "node i" for a non-finite rest position,
  /// and for an invalid material (see `validate`).
  CorotationalMembrane(const Positions& rest_positions, const Triangles& triangles,
                       const MembraneMaterial& material,
                       MembraneTangent tangent = MembraneTangent::corotational);

  /// E = Σ_f ½ t A_f ε_fᵀ C ε_f, J.
  double potential_energy(const ObjectState& state) const override;
  /// f += −Σ_f R_f K₀,f ū_f (N); `f` has 3·#V entries.
  void add_force(const ObjectState& state, Eigen::Ref<VectorX> f) const override;
  /// Appends scale·K (N/m): 81 triplets per triangle in topology-only order (triangle, then node a,
  /// node b, then row component i, column component j). K is R K₀ Rᵀ or the exact Hessian per
  /// `tangent()`. Allocates nothing once `K` has the capacity (#F·81 more entries).
  void add_stiffness(const ObjectState& state, double scale, Triplets& K) const override;
  /// Both, with one polar decomposition per triangle (bit-identical to the two calls).
  void add_force_and_stiffness(const ObjectState& state, double scale, Eigen::Ref<VectorX> f,
                               Triplets& K) const override;
  /// m += ρ t A_f / 3 on each of the 3 translation DOFs of each node of every triangle, kg.
  void add_lumped_mass(Eigen::Ref<VectorX> m) const override;

  /// 9×9 element tangent (N/m) of triangle `f` at `state`, DOF order (node a, component i) → 3a+i,
  /// for `tangent` (corotational R K₀ Rᵀ, or exact ∂²E_f/∂x²).
  Mat9 element_tangent(const ObjectState& state, Index f, MembraneTangent tangent) const;
  /// Polar rotation R_f (3×2, orthonormal columns: the current images of the rest frame axes
  /// e₁, e₂) of every triangle at `state`, `#F` entries.
  std::vector<Mat32> element_rotations(const ObjectState& state) const;
  /// Corotated stress σ = C ε of triangle `f` (Pa, 2×2 symmetric), in the triangle's rest 2-D frame
  /// P_f (equivalently: in the corotated frame R_f). In-plane membrane stress, not multiplied by t.
  Eigen::Matrix2d element_stress(const ObjectState& state, Index f) const;
  /// Plane-stress von Mises stress (Pa) of every triangle: sqrt(σ₀₀² − σ₀₀σ₁₁ + σ₁₁² + 3σ₀₁²).
  VectorX element_von_mises(const ObjectState& state) const;

  MembraneTangent tangent() const { return m_tangent; }
  void set_tangent(MembraneTangent tangent) { m_tangent = tangent; }
  const MembraneMaterial& material() const { return m_material; }
  Index node_count() const { return m_rest.rows(); }
  Index element_count() const { return m_triangles.rows(); }
  const Positions& rest_positions() const { return m_rest; }
  const Triangles& triangles() const { return m_triangles; }
  /// Rest area A_f, m².
  double rest_area(Index f) const { return m_area[static_cast<std::size_t>(f)]; }
  /// Rest 2-D frame P_f = [e₁ e₂] of triangle f (3×2, orthonormal columns, world frame).
  const Mat32& rest_frame(Index f) const { return m_frame[static_cast<std::size_t>(f)]; }
  /// Linear CST stiffness K₀,f = t A Bᵀ C B (N/m), 6×6, DOF order (node a, in-plane axis i) → 2a+i.
  const Mat6& element_stiffness(Index f) const { return m_stiffness[static_cast<std::size_t>(f)]; }

private:
  /// Current polar factors R, S of F and the small strain ε (Voigt, engineering shear) of triangle f.
  void element_kinematics(const ObjectState& state, Index f, Mat32& R, Eigen::Matrix2d& S,
                          Eigen::Vector3d& strain) const;
  /// element_tangent of triangle f from its kinematics.
  Mat9 element_tangent(Index f, const Mat32& R, const Eigen::Matrix2d& S, const Eigen::Vector3d& strain,
                       MembraneTangent tangent) const;
  /// force += the internal force of triangle f from its kinematics.
  void add_element_force(Index f, const Mat32& R, const Eigen::Vector3d& strain, Eigen::Ref<VectorX> force) const;
  /// Appends scale·Ke of triangle f (81 triplets, topology-only order).
  void append_element_tangent(Index f, const Mat9& Ke, double scale, Triplets& K) const;
  void check_state(const ObjectState& state) const;

  Positions m_rest;
  Triangles m_triangles;
  MembraneMaterial m_material;
  MembraneTangent m_tangent;
  Eigen::Matrix3d m_elasticity;  ///< plane-stress C (Pa), Voigt with engineering shear
  std::vector<Mat32> m_frame;    ///< P_f per triangle
  std::vector<Eigen::Matrix<double, 3, 2>> m_shape_gradients;  ///< rows ∇N_a in the rest 2-D frame, 1/m
  std::vector<double> m_area;    ///< A_f, m²
  std::vector<Mat6> m_stiffness; ///< K₀,f, N/m
};

}  // namespace isoneedle
