#pragma once
/// Tissue force model: corotational linear (P1) tetrahedra with an isotropic Hooke law and a
/// per-element rotation from the polar decomposition of the deformation gradient (docs/design.md §3.1).
/// Formulas, sign conventions and references: docs/mechanics/tetrahedra.md.
#include <string>
#include <vector>

#include "isoneedle/core/force_field.hpp"
#include "isoneedle/core/task_runner.hpp"
#include "isoneedle/core/state.hpp"
#include "isoneedle/core/types.hpp"

namespace isoneedle {

/// Isotropic linear-elastic material of a tetrahedral tissue mesh.
struct TetrahedronMaterial {
  double young_modulus;  ///< E, Pa (> 0)
  double poisson_ratio;  ///< ν, dimensionless (−1 < ν < 0.5)
  double density;        ///< ρ, kg/m³ (> 0)
};

/// Throws InputError (where = `where`) unless E > 0, −1 < ν < 0.5, ρ > 0, all finite.
void validate(const TetrahedronMaterial& material, const std::string& where = "tetrahedron material");

/// Which tangent `add_stiffness` assembles.
enum class TetrahedronTangent {
  /// K_e ≈ R K₀ Rᵀ (SOFA TetrahedronFEMForceField, method="polar"): symmetric positive
  /// semi-definite, ignores ∂R/∂x. The default used by the simulation.
  corotational,
  /// The exact Hessian of the corotated energy, R K₀ Rᵀ plus the ∂R/∂x term from the polar
  /// derivative (McAdams et al. 2011). Symmetric but indefinite under large strain.
  exact,
};

/// von Mises equivalent stress (Pa) of a symmetric 3×3 Cauchy stress σ (Pa):
/// σ_vm = sqrt(½[(σxx−σyy)² + (σyy−σzz)² + (σzz−σxx)²] + 3(σxy² + σyz² + σzx²)),
/// equal to sqrt(½[(σ1−σ2)² + (σ2−σ3)² + (σ3−σ1)²]) in principal stresses (von Mises 1913).
double von_mises_stress(const Mat3& cauchy_stress);

/// Corotational linear tetrahedra (Müller & Gross 2004; Nesme et al. 2005; SOFA
/// TetrahedronFEMForceField method="polar").
///
/// Per element e with nodes (0,1,2,3): D_m = [X₁−X₀, X₂−X₀, X₃−X₀] (rest, m),
/// D_s = [x₁−x₀, x₂−x₀, x₃−x₀] (current), F = D_s D_m⁻¹, F = R S (polar, R ∈ SO(3)),
/// corotated displacement ū_a = Rᵀ(x_a − x₀) − (X_a − X₀) (12-vector),
/// energy E_e = ½ ūᵀ K₀ ū with K₀ = V Bᵀ C B the 12×12 linear (constant-strain) stiffness,
/// force f_e = −R K₀ ū (R applied per node), which is the exact gradient −∂E_e/∂x because the
/// polar rotation makes the ∂R/∂x contribution vanish for an isotropic law.
/// The state must have 3 DOFs per node (no orientations). DOF numbering: node i owns 3i..3i+2.
class CorotationalTetrahedra final : public ForceField {
public:
  using Mat12 = Eigen::Matrix<double, 12, 12>;

  /// `rest_positions`: `#V by 3` rest node positions, m. `tetrahedra`: `#T by 4`, 0-based node
  /// indices, positively oriented (det D_m > 0). Throws InputError naming "element e" for an index
  /// out of range or a non-positive (or degenerate, |6V| ≤ 1e-12·ℓ³ with ℓ the longest edge) rest
  /// volume, naming "node i" for a non-finite rest position, and for an invalid material.
  CorotationalTetrahedra(const Positions& rest_positions, const Tetrahedra& tetrahedra,
                         const TetrahedronMaterial& material,
                         TetrahedronTangent tangent = TetrahedronTangent::corotational);

  /// E = Σ_e ½ ū_eᵀ K₀,e ū_e, J.
  double potential_energy(const ObjectState& state) const override;
  /// f += −Σ_e R_e K₀,e ū_e (N), `f` has 3·#V entries.
  void add_force(const ObjectState& state, Eigen::Ref<VectorX> f) const override;
  /// Appends scale·K (N/m): 144 triplets per element in topology-only order (element, then node a,
  /// node b, then row component i, column component j). K is R K₀ Rᵀ or the exact Hessian per
  /// `tangent()`. Never allocates once `K` has the capacity (#T·144 more entries).
  void add_stiffness(const ObjectState& state, double scale, Triplets& K) const override;
  /// Both, with one polar decomposition per element (bit-identical to the two calls).
  void add_force_and_stiffness(const ObjectState& state, double scale, Eigen::Ref<VectorX> f,
                               Triplets& K) const override;
  Index parallel_element_count() const override { return m_tets.rows(); }
  int entries_per_element() const override { return 144; }
  void add_force_and_stiffness_elements(const ObjectState& state, double scale, Index begin, Index end,
                                        Eigen::Ref<VectorX> f, Triplet* K) const override;
  void add_force_elements(const ObjectState& state, Index begin, Index end, Eigen::Ref<VectorX> f) const override;
  /// m += ρV_e/4 on each of the 3 translation DOFs of each node of every element, kg.
  void add_lumped_mass(Eigen::Ref<VectorX> m) const override;

  /// Per-element polar rotation R_e (proper, det = +1) at `state`, `#T` entries.
  std::vector<Mat3> element_rotations(const ObjectState& state) const;
  /// Corotated Cauchy stress σ = C ε(ū) of element `e` (Pa), ε the small strain of the corotated
  /// displacement, expressed in the element's corotated (rest-aligned) frame.
  Mat3 element_stress(const ObjectState& state, Index e) const;
  /// von Mises stress (Pa) of `element_stress` for every element, `#T` entries.
  VectorX element_von_mises(const ObjectState& state) const;
  /// Same, into `out` (resized to `#T` only if its size differs: no allocation per step); with a
  /// `runner`, the elements in ranges of at least 1000 on its threads (each element's value is its
  /// own: the same bits for any thread count).
  ///
  /// With `remember_rotations`, the element rotations are kept with a copy of `state.positions`
  /// (allocated once): a later force pass (add_force*, add_force_and_stiffness*) at the very same
  /// positions, bit for bit, takes them instead of a new polar decomposition — the same bits,
  /// because R is a function of the positions alone. The step's stress metric runs at the end of
  /// a step and the next step's forces at the same state, so each step decomposes once. Must not
  /// run while a force pass of this object runs on another thread; add_stiffness() (a background
  /// assembly) never reads the kept rotations.
  void element_von_mises(const ObjectState& state, VectorX& out, TaskRunner* runner = nullptr,
                         bool remember_rotations = false) const;
  /// Whether a force pass at `state` would take the kept rotations (see element_von_mises()).
  bool remembers_rotations_of(const ObjectState& state) const { return remembered_rotations(state) != nullptr; }

  TetrahedronTangent tangent() const { return m_tangent; }
  void set_tangent(TetrahedronTangent tangent) { m_tangent = tangent; }
  const TetrahedronMaterial& material() const { return m_material; }
  Index node_count() const { return m_rest.rows(); }
  Index element_count() const { return m_tets.rows(); }
  const Positions& rest_positions() const { return m_rest; }
  const Tetrahedra& tetrahedra() const { return m_tets; }
  /// Rest volume V_e, m³.
  double rest_volume(Index e) const { return m_volume[static_cast<std::size_t>(e)]; }
  /// Linear element stiffness K₀,e (N/m), 12×12, DOF order (node a, component i) → 3a+i.
  const Mat12& element_stiffness(Index e) const { return m_stiffness[static_cast<std::size_t>(e)]; }

private:
  /// Current F, R and corotated displacement ū of element e; R = remembered[e] when given (the
  /// kept rotations of these positions) instead of a polar decomposition.
  void element_kinematics(const ObjectState& state, Index e, Mat3& R, Eigen::Matrix<double, 12, 1>& u,
                          const Mat3* remembered = nullptr) const;
  /// σ = C B ū of element e (the element_stress() of its corotated displacement ū).
  Mat3 corotated_stress(Index e, const Eigen::Matrix<double, 12, 1>& u) const;
  /// The kept rotations when they are of `state.positions` (bit for bit), else nullptr.
  const Mat3* remembered_rotations(const ObjectState& state) const;
  /// Appends scale·K_e of element e given its rotation R, corotated displacement u and K₀u.
  void append_element_stiffness(Index e, const Mat3& R, const Eigen::Matrix<double, 12, 1>& u,
                                const Eigen::Matrix<double, 12, 1>& ku, double scale, Triplets& K) const;
  void write_element_stiffness(Index e, const Mat3& R, const Eigen::Matrix<double, 12, 1>& u,
                                const Eigen::Matrix<double, 12, 1>& ku, double scale, Triplet* K) const;

  Positions m_rest;
  Tetrahedra m_tets;
  TetrahedronMaterial m_material;
  TetrahedronTangent m_tangent;
  std::vector<Mat3> m_rest_shape_inverse;  ///< D_m⁻¹ per element, 1/m
  std::vector<double> m_volume;            ///< V per element, m³
  std::vector<Mat12> m_stiffness;          ///< K₀ per element, N/m
  std::vector<Eigen::Matrix<double, 6, 12>> m_strain_displacement;  ///< B per element, 1/m
  Eigen::Matrix<double, 6, 6> m_hooke;  ///< C (Voigt), Pa: the material's, made once
  /// Rotations kept by element_von_mises(remember_rotations) and the positions they are of.
  struct RotationMemo {
    Positions positions;
    std::vector<Mat3> rotations;
    bool valid = false;
  };
  mutable RotationMemo m_memo;
};

/// Polar rotation of a 3×3 deformation gradient: R ∈ SO(3) with F = R S, S symmetric. For
/// det F > 0 by scaled Newton iteration (Higham 1986; 3–6 cofactor steps, several times cheaper
/// than an SVD), else — or if it does not converge — by SVD F = U Σ Vᵀ, R = U Vᵀ, with the column
/// of U of the smallest singular value negated when det F < 0 (so S has one negative eigenvalue
/// and R stays a proper rotation). Both give the same R to rounding. Returns R; writes S.
Mat3 polar_rotation(const Mat3& F, Mat3* S = nullptr);

}  // namespace isoneedle
