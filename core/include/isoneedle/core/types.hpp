#pragma once
/// Common numeric types. SI units everywhere (m, kg, s, Pa, N, rad); double precision.
#include <Eigen/Core>
#include <Eigen/Geometry>
#include <Eigen/SparseCore>
#include <vector>

namespace isoneedle {

using Index = Eigen::Index;
using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;
using Quat = Eigen::Quaterniond;
using VectorX = Eigen::VectorXd;
using MatrixX = Eigen::MatrixXd;
/// Column-major sparse matrix, the layout CHOLMOD takes without copying.
using SparseMatrix = Eigen::SparseMatrix<double, Eigen::ColMajor, int>;
using Triplet = Eigen::Triplet<double, int>;
using Triplets = std::vector<Triplet>;
/// `#N by 3` node positions (one node per row).
using Positions = Eigen::Matrix<double, Eigen::Dynamic, 3>;
using Tetrahedra = Eigen::Matrix<int, Eigen::Dynamic, 4>;
using Triangles = Eigen::Matrix<int, Eigen::Dynamic, 3>;
using Edges = Eigen::Matrix<int, Eigen::Dynamic, 2>;

}  // namespace isoneedle
