//! Smooth timing curves shared by the robot and human generators.

use std::f32::consts::PI;

/// 0 at x <= 0, 1 at x >= 1, a half cosine in between (zero slope at both ends).
pub(crate) fn raised_cosine(x: f32) -> f32 {
    let x = x.clamp(0.0, 1.0);
    0.5 - 0.5 * (PI * x).cos()
}

/// 0 before `start`, easing up to 1 over `rise`, holding for `hold`, easing back to 0 over
/// `fall`.
pub(crate) fn window(t: f32, start: f32, rise: f32, hold: f32, fall: f32) -> f32 {
    let up = raised_cosine((t - start) / rise.max(1e-3));
    let down = raised_cosine((start + rise + hold + fall - t) / fall.max(1e-3));
    up.min(down)
}

/// Piecewise easing through `(time, value)` keys sorted by time; constant outside them.
pub(crate) fn keyframes<const N: usize>(t: f32, keys: &[(f32, [f32; N])]) -> [f32; N] {
    let Some(first) = keys.first() else {
        return [0.0; N];
    };
    if t <= first.0 {
        return first.1;
    }
    for pair in keys.windows(2) {
        let ((t0, a), (t1, b)) = (pair[0], pair[1]);
        if t <= t1 {
            let s = raised_cosine((t - t0) / (t1 - t0).max(1e-6));
            return std::array::from_fn(|k| a[k] + (b[k] - a[k]) * s);
        }
    }
    keys.last().map_or([0.0; N], |last| last.1)
}

/// One-dimensional [`keyframes`].
pub(crate) fn keyframes1(t: f32, keys: &[(f32, f32)]) -> f32 {
    let keys: Vec<(f32, [f32; 1])> = keys.iter().map(|&(t, v)| (t, [v])).collect();
    keyframes(t, &keys)[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curves_hit_their_ends() {
        assert_eq!(raised_cosine(-1.0), 0.0);
        assert_eq!(raised_cosine(2.0), 1.0);
        assert!((raised_cosine(0.5) - 0.5).abs() < 1e-6);
        assert_eq!(window(0.0, 0.5, 1.0, 1.0, 1.0), 0.0);
        assert_eq!(window(2.0, 0.5, 1.0, 1.0, 1.0), 1.0);
        assert_eq!(window(3.5, 0.5, 1.0, 1.0, 1.0), 0.0);
        let keys = [(0.0, 1.0), (1.0, 3.0), (2.0, -1.0)];
        assert_eq!(keyframes1(-1.0, &keys), 1.0);
        assert!((keyframes1(0.5, &keys) - 2.0).abs() < 1e-6);
        assert_eq!(keyframes1(1.0, &keys), 3.0);
        assert_eq!(keyframes1(5.0, &keys), -1.0);
    }
}
