#pragma once
// The end-effector control frame M (SPEC.md §5): origin at CP1, x towards CP2, CP3 in the
// xy plane with positive y:  x = (CP2 − CP1)/|·|,  z = normalise(x × (CP3 − CP1)),  y = z × x.

#include <Eigen/Core>

#include "geometry/datum.h"
#include "geometry/pose.h"

namespace photopose {

// W_from_M from the three control points measured in W. Throws when they are (nearly)
// coincident or collinear.
Pose WorldFromControlFrame(const Eigen::Vector3d& cp1, const Eigen::Vector3d& cp2, const Eigen::Vector3d& cp3);

// W_from_M from N ≥ 3 points measured in W and their nominal coordinates in M (a tool
// definition), by a weighted datum transform without scale. The residuals show how well the
// tool definition fits the measurement.
DatumResult WorldFromControlFrameFit(const Eigen::Ref<const Points3>& nominal_in_M,
                                     const Eigen::Ref<const Points3>& measured_in_W,
                                     const Eigen::VectorXd& weights = Eigen::VectorXd());

}  // namespace photopose
