//! The rotation quaternion of the motion maths, with the operations in the forms HumanML3D's
//! code uses (so that features and joints match its output to float precision).

use std::ops::Mul;

use super::Joint;
use crate::motion::vec3::{cross, dot, unit};

/// A rotation quaternion (w, x, y, z); the operations assume unit length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quat {
    pub w: f32,
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

impl Quat {
    pub const IDENTITY: Quat = Quat::new(1.0, 0.0, 0.0, 0.0);

    pub const fn new(w: f32, x: f32, y: f32, z: f32) -> Self {
        Self { w, x, y, z }
    }

    /// Right-handed rotation by `angle` radians about `axis` (any length); a zero or
    /// non-finite axis gives the identity.
    pub fn from_axis_angle(axis: Joint, angle: f32) -> Self {
        let Some(axis) = unit(axis) else {
            return Self::IDENTITY;
        };
        let (sin, cos) = (angle / 2.0).sin_cos();
        Self::new(cos, axis[0] * sin, axis[1] * sin, axis[2] * sin)
    }

    /// Rotation about +Y; positive angles turn a body facing +Z towards its left (+X).
    pub fn from_yaw(angle: f32) -> Self {
        Self::from_axis_angle([0.0, 1.0, 0.0], angle)
    }

    /// The shortest-arc rotation taking the direction of `from` to the direction of `to`.
    /// Zero or non-finite vectors give the identity.
    pub fn between(from: Joint, to: Joint) -> Self {
        let (Some(a), Some(b)) = (unit(from), unit(to)) else {
            return Self::IDENTITY;
        };
        let cos = dot(a, b);
        if cos < -1.0 + 1e-6 {
            return half_turn_perpendicular_to(a);
        }
        let axis = cross(a, b);
        Self::new(1.0 + cos, axis[0], axis[1], axis[2]).normalized()
    }

    /// The conjugate, which is the inverse for unit quaternions.
    pub fn inverse(self) -> Self {
        Self::new(self.w, -self.x, -self.y, -self.z)
    }

    pub fn normalized(self) -> Self {
        let norm = (self.w * self.w + self.x * self.x + self.y * self.y + self.z * self.z).sqrt();
        if norm > 0.0 && norm.is_finite() {
            Self::new(self.w / norm, self.x / norm, self.y / norm, self.z / norm)
        } else {
            Self::IDENTITY
        }
    }

    pub fn rotate(self, v: Joint) -> Joint {
        // v + 2 (w (u x v) + u x (u x v)): the form HumanML3D uses, kept for bitwise-close parity.
        let u = [self.x, self.y, self.z];
        let uv = cross(u, v);
        let uuv = cross(u, uv);
        std::array::from_fn(|k| v[k] + 2.0 * (self.w * uv[k] + uuv[k]))
    }

    /// Row-major 3x3 rotation matrix.
    pub fn to_matrix(self) -> [[f32; 3]; 3] {
        let Self { w, x, y, z } = self;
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

    /// The continuous 6-D representation: the matrix's first column, then its second.
    pub fn to_cont6d(self) -> [f32; 6] {
        let m = self.to_matrix();
        [m[0][0], m[1][0], m[2][0], m[0][1], m[1][1], m[2][1]]
    }

    pub fn to_array(self) -> [f32; 4] {
        [self.w, self.x, self.y, self.z]
    }
}

impl Mul for Quat {
    type Output = Quat;

    /// Hamilton product: `(a * b).rotate(v) == a.rotate(b.rotate(v))`.
    fn mul(self, r: Quat) -> Quat {
        let l = self;
        Quat::new(
            l.w * r.w - l.x * r.x - l.y * r.y - l.z * r.z,
            l.w * r.x + l.x * r.w + l.y * r.z - l.z * r.y,
            l.w * r.y - l.x * r.z + l.y * r.w + l.z * r.x,
            l.w * r.z + l.x * r.y - l.y * r.x + l.z * r.w,
        )
    }
}

/// Opposite directions have no unique shortest arc; any half turn about a perpendicular works.
fn half_turn_perpendicular_to(a: Joint) -> Quat {
    let helper = if a[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    unit(cross(a, helper)).map_or(Quat::IDENTITY, |axis| {
        Quat::new(0.0, axis[0], axis[1], axis[2])
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::human::testing::max_abs_diff;

    #[test]
    fn quaternion_helpers_agree() {
        let q = Quat::from_axis_angle([0.0, 0.0, 2.0], std::f32::consts::FRAC_PI_2);
        let v = q.rotate([1.0, 0.0, 0.0]);
        assert!(max_abs_diff(v, [0.0, 1.0, 0.0]) < 1e-6);
        assert!(max_abs_diff(q.inverse().rotate(v), [1.0, 0.0, 0.0]) < 1e-6);
        let p = Quat::from_yaw(0.3);
        assert!(max_abs_diff((p * q).rotate(v), p.rotate(q.rotate(v))) < 1e-6);
        let opposite = Quat::between([0.0, -1.0, 0.0], [0.0, 1.0, 0.0]);
        assert!(max_abs_diff(opposite.rotate([0.0, -1.0, 0.0]), [0.0, 1.0, 0.0]) < 1e-6);
        let arc = Quat::between([0.0, 0.0, 3.0], [1.0, 0.0, 1.0]);
        let expected = std::f32::consts::FRAC_1_SQRT_2;
        assert!(max_abs_diff(arc.rotate([0.0, 0.0, 1.0]), [expected, 0.0, expected]) < 1e-6);
        assert_eq!(Quat::between([0.0; 3], [1.0, 0.0, 0.0]), Quat::IDENTITY);
        let m = Quat::from_yaw(0.4).to_matrix();
        let rotated = Quat::from_yaw(0.4).rotate([1.0, 2.0, 3.0]);
        let by_matrix: Joint = std::array::from_fn(|r| dot(m[r], [1.0, 2.0, 3.0]));
        assert!(max_abs_diff(rotated, by_matrix) < 1e-6);
    }
}
