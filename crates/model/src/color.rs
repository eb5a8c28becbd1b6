//! Colour conversions, BT.601 limited range ("studio swing": Y 16–235, U and V 16–240), the
//! encoding V4L2 cameras deliver in YUYV; and relighting a pixel.

use crate::camera::Rgb;

fn encode(r: f64, g: f64, b: f64) -> (u8, u8, u8) {
    let y = 16.0 + (65.481 * r + 128.553 * g + 24.966 * b) / 255.0;
    let u = 128.0 + (-37.797 * r - 74.203 * g + 112.0 * b) / 255.0;
    let v = 128.0 + (112.0 * r - 93.786 * g - 18.214 * b) / 255.0;
    let q = |x: f64| x.round().clamp(0.0, 255.0) as u8;
    (q(y), q(u), q(v))
}

fn decode(y: u8, u: u8, v: u8) -> [f64; 3] {
    let y = (f64::from(y) - 16.0) * 1.164_383;
    let u = f64::from(u) - 128.0;
    let v = f64::from(v) - 128.0;
    [
        (y + 1.596_027 * v).clamp(0.0, 255.0),
        (y - 0.391_762 * u - 0.812_968 * v).clamp(0.0, 255.0),
        (y + 2.017_232 * u).clamp(0.0, 255.0),
    ]
}

/// RGB to (Y, U, V), BT.601 limited range, rounded.
pub fn rgb_to_yuv(c: Rgb) -> (u8, u8, u8) {
    encode(f64::from(c.0), f64::from(c.1), f64::from(c.2))
}

/// (Y, U, V) BT.601 limited range to RGB, rounded and clamped.
pub fn yuv_to_rgb(y: u8, u: u8, v: u8) -> Rgb {
    let [r, g, b] = decode(y, u, v);
    Rgb(r.round() as u8, g.round() as u8, b.round() as u8)
}

/// The pixel (Y, U, V) under `gain` times the light: its RGB code values scaled and clipped
/// at 255, as a camera with a power-law tone curve records more or less light (the curve is
/// homogeneous, so a gain on the light is a gain on the code values).
pub fn relit(y: u8, u: u8, v: u8, gain: f64) -> (u8, u8, u8) {
    let [r, g, b] = decode(y, u, v).map(|c| (c * gain).clamp(0.0, 255.0));
    encode(r, g, b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values_and_round_trip() {
        assert_eq!(rgb_to_yuv(Rgb(0, 0, 0)), (16, 128, 128));
        assert_eq!(rgb_to_yuv(Rgb(255, 255, 255)), (235, 128, 128));
        // pure red: the BT.601 reference values
        assert_eq!(rgb_to_yuv(Rgb(255, 0, 0)), (81, 90, 240));
        for c in [
            Rgb(215, 35, 35),
            Rgb(40, 175, 50),
            Rgb(35, 70, 215),
            Rgb(128, 128, 128),
        ] {
            let (y, u, v) = rgb_to_yuv(c);
            let back = yuv_to_rgb(y, u, v);
            for (a, b) in [(c.0, back.0), (c.1, back.1), (c.2, back.2)] {
                assert!(a.abs_diff(b) <= 2, "{c:?} → {back:?}");
            }
            assert_eq!(relit(y, u, v, 1.0), (y, u, v));
        }
    }

    #[test]
    fn relighting_scales_the_code_values_and_clips_them() {
        // within a code value: the sample itself is rounded
        let near = |a: (u8, u8, u8), b: (u8, u8, u8)| {
            a.0.abs_diff(b.0) <= 1 && a.1.abs_diff(b.1) <= 1 && a.2.abs_diff(b.2) <= 1
        };
        let (y, u, v) = rgb_to_yuv(Rgb(100, 40, 20));
        assert!(near(relit(y, u, v, 2.0), rgb_to_yuv(Rgb(200, 80, 40))));
        // the bright channel clips: 150 × 2 is 255, the others scale
        let (y, u, v) = rgb_to_yuv(Rgb(150, 40, 20));
        assert!(near(relit(y, u, v, 2.0), rgb_to_yuv(Rgb(255, 80, 40))));
        assert!(!near(relit(y, u, v, 2.0), rgb_to_yuv(Rgb(255, 80, 80))));
    }
}
