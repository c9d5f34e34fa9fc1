//! Rotation maths of the BVH exporter and reader, in f64: rotation matrices, Euler angles in a
//! given axis order, the shortest arc between two directions and least-squares rotation fits.

use std::f64::consts::{PI, TAU};

use super::Axis;
use crate::motion::vec3::{cross, distance_squared, dot, unit, Vec3};

/// Row-major rotation matrix acting on column vectors.
pub(super) type Mat3 = [[f64; 3]; 3];

pub(super) const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// Below this cosine of the middle Euler angle the outer and inner axes coincide to within
/// 1e-7 rad, and splitting the rotation between them becomes noise.
const GIMBAL_EPS: f64 = 1e-7;

/// Euler angles (radians, outermost axis first) with `R = R_a(angles[0]) R_b(angles[1])
/// R_c(angles[2])` for `order = [a, b, c]` (three different axes). Of the two solutions and
/// their 2-pi shifts it returns the one closest to `previous`, or the one with the middle
/// angle in [-pi/2, pi/2] when there is no previous frame.
pub(super) fn euler_angles(m: Mat3, order: [Axis; 3], previous: Option<Vec3<f64>>) -> Vec3<f64> {
    let [i, j, k] = order.map(Axis::index);
    // +1 when (i, j, k) is a cyclic permutation of (x, y, z).
    let s = if (j + 3 - i) % 3 == 1 { 1.0 } else { -1.0 };
    let cos_middle = m[i][i].hypot(m[i][j]);
    let middle = (s * m[i][k]).atan2(cos_middle);
    let angles = if cos_middle > GIMBAL_EPS {
        [
            (-s * m[j][k]).atan2(m[k][k]),
            middle,
            (-s * m[i][j]).atan2(m[i][i]),
        ]
    } else {
        // Outer and inner axes coincide, so only their combined turn is known: keep the
        // previous inner angle and give the rest to the outer axis. Axis j is left alone by
        // the middle rotation, so column j of R R_k(-inner) is the outer rotation of e_j.
        let inner = previous.map_or(0.0, |p| p[2]);
        let outer = matmul(m, axis_rotation(order[2], -inner));
        [(s * outer[k][j]).atan2(outer[j][j]), middle, inner]
    };
    let Some(previous) = previous else {
        return angles;
    };
    let [a, b, c] = angles;
    // R_i(a + pi) R_j(pi - b) R_k(c + pi) is the same rotation.
    [angles, [a + PI, PI - b, c + PI]]
        .map(|candidate| {
            let shifted: Vec3<f64> =
                std::array::from_fn(|n| nearest_turn(candidate[n], previous[n]));
            (distance_squared(shifted, previous), shifted)
        })
        .into_iter()
        .min_by(|x, y| x.0.total_cmp(&y.0))
        .map_or(angles, |(_, shifted)| shifted)
}

/// `angle` plus the whole number of turns that brings it closest to `reference`.
fn nearest_turn(angle: f64, reference: f64) -> f64 {
    angle + TAU * ((reference - angle) / TAU).round()
}

pub(super) fn axis_rotation(axis: Axis, angle: f64) -> Mat3 {
    let (sin, cos) = angle.sin_cos();
    match axis {
        Axis::X => [[1.0, 0.0, 0.0], [0.0, cos, -sin], [0.0, sin, cos]],
        Axis::Y => [[cos, 0.0, sin], [0.0, 1.0, 0.0], [-sin, 0.0, cos]],
        Axis::Z => [[cos, -sin, 0.0], [sin, cos, 0.0], [0.0, 0.0, 1.0]],
    }
}

/// The smallest rotation taking the direction of `from` onto the direction of `to`.
pub(super) fn shortest_arc(from: Vec3<f64>, to: Vec3<f64>) -> Mat3 {
    let (Some(a), Some(b)) = (unit(from), unit(to)) else {
        return IDENTITY;
    };
    let cos = dot(a, b);
    if cos < -1.0 + 1e-12 {
        // Opposite directions: every half turn about a perpendicular axis is shortest.
        let helper = if a[0].abs() < 0.9 {
            [1.0, 0.0, 0.0]
        } else {
            [0.0, 1.0, 0.0]
        };
        let axis = unit(cross(a, helper)).unwrap_or([0.0, 0.0, 1.0]);
        return quat_to_matrix([0.0, axis[0], axis[1], axis[2]]);
    }
    let axis = cross(a, b);
    quat_to_matrix([1.0 + cos, axis[0], axis[1], axis[2]])
}

/// The rotation R maximising the sum of `target . (R rest)` over the pairs, which minimises
/// the summed squared distances `|R rest - target|^2` (Horn 1987: the quaternion is the
/// eigenvector of the largest eigenvalue of a symmetric 4x4 matrix).
pub(super) fn best_fit_rotation(pairs: impl IntoIterator<Item = (Vec3<f64>, Vec3<f64>)>) -> Mat3 {
    let mut s = [[0.0; 3]; 3];
    for (rest, target) in pairs {
        for (row, r) in s.iter_mut().zip(rest) {
            for (entry, t) in row.iter_mut().zip(target) {
                *entry += r * t;
            }
        }
    }
    let [[xx, xy, xz], [yx, yy, yz], [zx, zy, zz]] = s;
    let n = [
        [xx + yy + zz, yz - zy, zx - xz, xy - yx],
        [yz - zy, xx - yy - zz, xy + yx, zx + xz],
        [zx - xz, xy + yx, -xx + yy - zz, yz + zy],
        [xy - yx, zx + xz, yz + zy, -xx - yy + zz],
    ];
    quat_to_matrix(dominant_eigenvector(n))
}

/// Cyclic Jacobi sweeps; for a 4x4 matrix a handful reach double precision.
fn dominant_eigenvector(mut a: [[f64; 4]; 4]) -> [f64; 4] {
    let mut v = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    for _ in 0..32 {
        let mut off_diagonal = 0.0;
        let mut total = 0.0;
        for (p, row) in a.iter().enumerate() {
            for (q, value) in row.iter().enumerate() {
                total += value * value;
                if p != q {
                    off_diagonal += value * value;
                }
            }
        }
        if off_diagonal <= 1e-30 * total {
            break;
        }
        for p in 0..3 {
            for q in p + 1..4 {
                if a[p][q] == 0.0 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + theta.mul_add(theta, 1.0).sqrt());
                let c = 1.0 / t.mul_add(t, 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (kp, kq) = (row[p], row[q]);
                    row[p] = c * kp - s * kq;
                    row[q] = s * kp + c * kq;
                }
                let (row_p, row_q) = (a[p], a[q]);
                for (k, (&pk, &qk)) in row_p.iter().zip(&row_q).enumerate() {
                    a[p][k] = c * pk - s * qk;
                    a[q][k] = s * pk + c * qk;
                }
                for row in v.iter_mut() {
                    let (kp, kq) = (row[p], row[q]);
                    row[p] = c * kp - s * kq;
                    row[q] = s * kp + c * kq;
                }
            }
        }
    }
    let best = (0..4)
        .max_by(|&x, &y| a[x][x].total_cmp(&a[y][y]))
        .unwrap_or(0);
    v.map(|row| row[best])
}

/// Rotation matrix of the quaternion (w, x, y, z), which need not be normalised.
fn quat_to_matrix(q: [f64; 4]) -> Mat3 {
    let length = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(length > 0.0 && length.is_finite()) {
        return IDENTITY;
    }
    let [w, x, y, z] = q.map(|v| v / length);
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

pub(super) fn matmul(a: Mat3, b: Mat3) -> Mat3 {
    std::array::from_fn(|r| std::array::from_fn(|c| (0..3).map(|k| a[r][k] * b[k][c]).sum()))
}

pub(super) fn rotate(m: Mat3, v: Vec3<f64>) -> Vec3<f64> {
    m.map(|row| dot(row, v))
}

pub(super) fn transpose(m: Mat3) -> Mat3 {
    std::array::from_fn(|r| std::array::from_fn(|c| m[c][r]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn compose(order: [Axis; 3], angles: Vec3<f64>) -> Mat3 {
        (0..3).fold(IDENTITY, |m, n| {
            matmul(m, axis_rotation(order[n], angles[n]))
        })
    }

    fn matrix_error(a: Mat3, b: Mat3) -> f64 {
        a.iter()
            .flatten()
            .zip(b.iter().flatten())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn euler_angles_rebuild_the_rotation_in_every_order() {
        let axes = [Axis::X, Axis::Y, Axis::Z];
        let mut orders = Vec::new();
        for a in axes {
            for b in axes {
                for c in axes {
                    if a != b && b != c && a != c {
                        orders.push([a, b, c]);
                    }
                }
            }
        }
        assert_eq!(orders.len(), 6);
        let half_pi = std::f64::consts::FRAC_PI_2;
        let samples = [
            [0.3, -0.4, 1.2],
            [-2.9, 1.1, 3.0],
            [0.2, half_pi, -0.7],
            [1.0, -half_pi, 0.4],
            [0.1, half_pi - 1e-9, 0.2],
            [0.0, 0.0, 0.0],
            [PI, 0.0, -PI],
        ];
        for order in orders {
            for angles in samples {
                let m = compose(order, angles);
                let found = euler_angles(m, order, None);
                assert!(found[1].abs() <= half_pi + 1e-12);
                assert!(
                    matrix_error(compose(order, found), m) < 1e-9,
                    "{order:?} {angles:?}"
                );
                let [a, b, c] = angles;
                let alternate = compose(order, [a + PI, PI - b, c + PI]);
                assert!(matrix_error(alternate, m) < 1e-12, "{order:?}");
                let near = euler_angles(m, order, Some([a + 4.0 * PI, b, c - 2.0 * PI]));
                assert!(matrix_error(compose(order, near), m) < 1e-9);
                if (b.abs() - half_pi).abs() > 1e-6 {
                    assert!(distance_squared(near, [a + 4.0 * PI, b, c - 2.0 * PI]) < 1e-18);
                } else {
                    // In gimbal lock the inner angle stays where the previous frame had it.
                    assert!(
                        (near[2] - (c - 2.0 * PI)).abs() < 1e-12,
                        "{order:?} {near:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn rotation_fits_recover_known_rotations() {
        let truth = compose([Axis::Z, Axis::Y, Axis::X], [0.7, -1.1, 2.5]);
        let rest = [[1.0, 0.0, 0.0], [-1.0, 0.2, 0.0], [0.0, 1.0, 0.3]];
        let fit = best_fit_rotation(rest.map(|r| (r, rotate(truth, r))));
        assert!(matrix_error(fit, truth) < 1e-12);
        let half_turn = compose([Axis::Y, Axis::Z, Axis::X], [PI, 0.0, 0.0]);
        let fit = best_fit_rotation(rest.map(|r| (r, rotate(half_turn, r))));
        assert!(matrix_error(fit, half_turn) < 1e-12);

        let arc = shortest_arc([0.0, -2.0, 0.0], [0.0, 0.0, 1.0]);
        assert!(matrix_error(arc, axis_rotation(Axis::X, -std::f64::consts::FRAC_PI_2)) < 1e-12);
        let opposite = shortest_arc([0.0, 1.0, 0.0], [0.0, -3.0, 0.0]);
        assert!(distance_squared(rotate(opposite, [0.0, 1.0, 0.0]), [0.0, -1.0, 0.0]) < 1e-24);
    }
}
