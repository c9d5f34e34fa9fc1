//! 3-D vector arithmetic on plain `[T; 3]` arrays: the one copy of the helpers that all motion
//! maths shares (HumanML3D joints in f32, the BVH rig fit in f64, the lab's procedural bodies).
//!
//! Plain arrays rather than a vector type because poses travel as `[[f32; 3]; 22]` through the
//! engine, the server and the lab. Each helper keeps the evaluation order of the hand-written
//! code it replaced, so results are bit-identical to it and the parity fixtures keep their
//! figures.

use std::ops::{Add, Div, Mul, Sub};

/// A position, offset or direction in 3-D.
pub type Vec3<T> = [T; 3];

/// The float types the helpers work on.
pub trait Scalar:
    Copy
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
{
    const ZERO: Self;
    const ONE: Self;
    fn sqrt(self) -> Self;
    fn is_finite(self) -> bool;
}

impl Scalar for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    fn is_finite(self) -> bool {
        f32::is_finite(self)
    }
}

impl Scalar for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
}

pub fn add<T: Scalar>(a: Vec3<T>, b: Vec3<T>) -> Vec3<T> {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub fn sub<T: Scalar>(a: Vec3<T>, b: Vec3<T>) -> Vec3<T> {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub fn scale<T: Scalar>(v: Vec3<T>, s: T) -> Vec3<T> {
    [v[0] * s, v[1] * s, v[2] * s]
}

pub fn dot<T: Scalar>(a: Vec3<T>, b: Vec3<T>) -> T {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Right-handed cross product.
pub fn cross<T: Scalar>(a: Vec3<T>, b: Vec3<T>) -> Vec3<T> {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Euclidean length.
pub fn norm<T: Scalar>(v: Vec3<T>) -> T {
    dot(v, v).sqrt()
}

pub fn distance_squared<T: Scalar>(a: Vec3<T>, b: Vec3<T>) -> T {
    let d = sub(a, b);
    dot(d, d)
}

/// `a` at `t = 0`, `b` at `t = 1`.
pub fn lerp<T: Scalar>(a: Vec3<T>, b: Vec3<T>, t: T) -> Vec3<T> {
    add(a, scale(sub(b, a), t))
}

/// The direction of `v`; `None` for a zero or non-finite vector.
pub fn unit<T: Scalar>(v: Vec3<T>) -> Option<Vec3<T>> {
    unit_if_longer(v, T::ZERO)
}

/// The direction of `v` when its length is finite and above `min_length`, which lets callers
/// treat nearly-zero vectors, whose direction is mostly rounding noise, as having none.
pub fn unit_if_longer<T: Scalar>(v: Vec3<T>, min_length: T) -> Option<Vec3<T>> {
    let n = norm(v);
    (n > min_length && n.is_finite()).then(|| scale(v, T::ONE / n))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn helpers_compute_the_textbook_values() {
        let (a, b) = ([1.0f32, 2.0, 3.0], [-2.0f32, 0.5, 4.0]);
        assert_eq!(add(a, b), [-1.0, 2.5, 7.0]);
        assert_eq!(sub(a, b), [3.0, 1.5, -1.0]);
        assert_eq!(scale(a, 2.0), [2.0, 4.0, 6.0]);
        assert_eq!(dot(a, b), 11.0);
        assert_eq!(cross([1.0f64, 0.0, 0.0], [0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]);
        assert_eq!(norm([3.0f64, 4.0, 12.0]), 13.0);
        assert_eq!(distance_squared(a, b), 9.0 + 2.25 + 1.0);
        assert_eq!(lerp(a, b, 0.5), [-0.5, 1.25, 3.5]);
        assert_eq!(unit([0.0f32, 0.0, 2.0]), Some([0.0, 0.0, 1.0]));
        assert_eq!(unit([0.0f32; 3]), None);
        assert_eq!(unit([f64::NAN, 0.0, 1.0]), None);
        assert_eq!(unit_if_longer([1e-7f32, 0.0, 0.0], 1e-6), None);
        assert_eq!(
            unit_if_longer([1e-7f32, 0.0, 0.0], 0.0),
            Some([1.0, 0.0, 0.0])
        );
    }
}
