//! Colour conversions, BT.601 limited range ("studio swing": Y 16–235, U and V 16–240), the
//! encoding V4L2 cameras deliver in YUYV and the one OpenCV's `COLOR_YUV2BGR_YUYV` decodes.
//! YUYV packs two pixels in four bytes: Y0 U Y1 V, the pair sharing U and V.

pub use crate::color::{rgb_to_yuv, yuv_to_rgb};

use crate::camera::Rgb;

/// Converts a packed BGR image (`width`×`height`, rows of `3·width` bytes) to YUYV in `out`
/// (`2·width·height` bytes). `width` must be even.
pub fn bgr_to_yuyv(bgr: &[u8], width: usize, height: usize, out: &mut [u8]) {
    debug_assert!(
        width.is_multiple_of(2)
            && bgr.len() >= width * height * 3
            && out.len() >= width * height * 2
    );
    for (src, dst) in bgr
        .chunks_exact(6)
        .zip(out.chunks_exact_mut(4))
        .take(width * height / 2)
    {
        let (y0, u0, v0) = rgb_to_yuv(Rgb(src[2], src[1], src[0]));
        let (y1, u1, v1) = rgb_to_yuv(Rgb(src[5], src[4], src[3]));
        dst[0] = y0;
        dst[1] = (u16::from(u0) + u16::from(u1)).div_ceil(2) as u8;
        dst[2] = y1;
        dst[3] = (u16::from(v0) + u16::from(v1)).div_ceil(2) as u8;
    }
}

/// Converts YUYV to packed RGB (for writing images people look at).
pub fn yuyv_to_rgb(yuyv: &[u8], out: &mut Vec<u8>) {
    out.clear();
    for px in yuyv.chunks_exact(4) {
        for y in [px[0], px[2]] {
            let c = yuv_to_rgb(y, px[1], px[3]);
            out.extend_from_slice(&[c.0, c.1, c.2]);
        }
    }
}

/// A YUYV image (`width`×`height`, rows of `stride` bytes) at half size in packed RGB:
/// one output pixel per pixel pair of every other row, its Y the pair's mean (for a viewer:
/// a quarter of the pixels, no filtering beyond that). `out` holds
/// `(width/2)·(height/2)·3` bytes after; a short buffer converts the rows it holds.
pub fn yuyv_to_rgb_half(
    yuyv: &[u8],
    width: usize,
    height: usize,
    stride: usize,
    out: &mut Vec<u8>,
) {
    out.clear();
    let row_bytes = (width / 2) * 4;
    for row in (0..height - height % 2).step_by(2) {
        let Some(src) = yuyv.get(row * stride..row * stride + row_bytes) else {
            break;
        };
        for px in src.chunks_exact(4) {
            let y = ((u16::from(px[0]) + u16::from(px[2])) / 2) as u8;
            let c = yuv_to_rgb(y, px[1], px[3]);
            out.extend_from_slice(&[c.0, c.1, c.2]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_size_takes_every_other_row_and_pair() {
        // 4x2 image: row 0 two pairs (white, black), row 1 anything (skipped)
        let w = yuv_to_rgb(235, 128, 128);
        let b = yuv_to_rgb(16, 128, 128);
        let (ry, ru, rv) = rgb_to_yuv(Rgb(255, 0, 0));
        let img = [
            235, 128, 235, 128, 16, 128, 16, 128, // row 0
            ry, ru, ry, rv, ry, ru, ry, rv, // row 1
        ];
        let mut out = Vec::new();
        yuyv_to_rgb_half(&img, 4, 2, 8, &mut out);
        assert_eq!(out, vec![w.0, w.1, w.2, b.0, b.1, b.2]);
        // a truncated buffer: what it holds, never a panic
        yuyv_to_rgb_half(&img[..4], 4, 2, 8, &mut out);
        assert!(out.is_empty());
        yuyv_to_rgb_half(&img, 4, 4, 8, &mut out);
        assert_eq!(out.len(), 6);
    }
}
