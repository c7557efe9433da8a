//! Textures: an RGB image with a box-filtered mip pyramid, sampled bilinearly with wrap-around,
//! and the procedural generators behind the built-in objects and the scene (textures rich in
//! corners and blobs, so that ORB/SIFT-like detectors find plenty of features).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sixdope_geom::Image;

/// One mip level: row-major RGB texels.
#[derive(Debug, Clone)]
struct Level {
    width: usize,
    height: usize,
    texels: Vec<[u8; 3]>,
}

/// An RGB texture with its mip pyramid (level 0 = full resolution, each next level halves both
/// sides). UV convention of OBJ files: `u` runs left to right, `v` bottom to top, both in `[0, 1]`
/// over the image and wrapping outside.
#[derive(Debug, Clone)]
pub struct Texture {
    levels: Vec<Level>,
}

impl Texture {
    /// Builds a texture and its mip pyramid from an RGB image (any non-zero size).
    pub fn from_image(image: &Image<[u8; 3]>) -> Self {
        let (w, h) = image.size();
        let mut levels = vec![Level {
            width: w.max(1),
            height: h.max(1),
            texels: if w * h == 0 {
                vec![[128; 3]]
            } else {
                image.as_slice().to_vec()
            },
        }];
        loop {
            let prev = levels.last().expect("at least one level");
            if prev.width <= 1 && prev.height <= 1 {
                break;
            }
            let nw = (prev.width / 2).max(1);
            let nh = (prev.height / 2).max(1);
            let mut texels = Vec::with_capacity(nw * nh);
            for y in 0..nh {
                for x in 0..nw {
                    let mut acc = [0u32; 3];
                    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        let sx = (2 * x + dx).min(prev.width - 1);
                        let sy = (2 * y + dy).min(prev.height - 1);
                        let t = prev.texels[sy * prev.width + sx];
                        for c in 0..3 {
                            acc[c] += t[c] as u32;
                        }
                    }
                    texels.push([
                        ((acc[0] + 2) / 4) as u8,
                        ((acc[1] + 2) / 4) as u8,
                        ((acc[2] + 2) / 4) as u8,
                    ]);
                }
            }
            levels.push(Level {
                width: nw,
                height: nh,
                texels,
            });
        }
        Self { levels }
    }

    /// A 1x1 texture of one colour (untextured models).
    pub fn solid(rgb: [u8; 3]) -> Self {
        Self::from_image(&Image::filled(1, 1, rgb))
    }

    /// Full-resolution size `(width, height)` in texels.
    pub fn size(&self) -> (usize, usize) {
        (self.levels[0].width, self.levels[0].height)
    }

    /// Number of mip levels.
    pub fn levels(&self) -> usize {
        self.levels.len()
    }

    /// The full-resolution image.
    pub fn image(&self) -> Image<[u8; 3]> {
        let l = &self.levels[0];
        Image::from_vec(l.width, l.height, l.texels.clone()).expect("level buffer matches size")
    }

    /// Bilinear sample of mip `level` (clamped to the pyramid) at UV `(u, v)`, as RGB in
    /// `[0, 255]`. Texel `(i, j)` has its centre at `u = (i + 0.5) / width`,
    /// `v = 1 - (j + 0.5) / height`; coordinates wrap around.
    #[inline]
    pub fn sample(&self, level: usize, u: f32, v: f32) -> [f32; 3] {
        let l = &self.levels[level.min(self.levels.len() - 1)];
        let x = u * l.width as f32 - 0.5;
        let y = (1.0 - v) * l.height as f32 - 0.5;
        if !(x.is_finite() && y.is_finite()) {
            return [0.0; 3];
        }
        // floor() is a libm call on baseline x86-64; a cast and a fix-up is not.
        let ix = {
            let i = x as i64;
            if (i as f32) > x { i - 1 } else { i }
        };
        let iy = {
            let i = y as i64;
            if (i as f32) > y { i - 1 } else { i }
        };
        let ax = x - ix as f32;
        let ay = y - iy as f32;
        // Integer division is slow: wrap only when outside the texture.
        let x0 = if ix >= 0 && ix < l.width as i64 {
            ix as usize
        } else {
            ix.rem_euclid(l.width as i64) as usize
        };
        let y0 = if iy >= 0 && iy < l.height as i64 {
            iy as usize
        } else {
            iy.rem_euclid(l.height as i64) as usize
        };
        let x1 = if x0 + 1 == l.width { 0 } else { x0 + 1 };
        let y1 = if y0 + 1 == l.height { 0 } else { y0 + 1 };
        let t00 = l.texels[y0 * l.width + x0];
        let t10 = l.texels[y0 * l.width + x1];
        let t01 = l.texels[y1 * l.width + x0];
        let t11 = l.texels[y1 * l.width + x1];
        let mut out = [0.0f32; 3];
        for c in 0..3 {
            let top = t00[c] as f32 + (t10[c] as f32 - t00[c] as f32) * ax;
            let bot = t01[c] as f32 + (t11[c] as f32 - t01[c] as f32) * ax;
            out[c] = top + (bot - top) * ay;
        }
        out
    }
}

/// A canvas for procedural textures, with optional horizontal wrap-around (for labels wrapped
/// around a can, so shapes cross the seam without a cut).
pub(crate) struct Canvas {
    pub(crate) width: usize,
    pub(crate) height: usize,
    pub(crate) px: Vec<[u8; 3]>,
    pub(crate) wrap_x: bool,
    /// Drawing is clipped to `[x0, y0, x1, y1)` (pixels).
    pub(crate) clip: [i64; 4],
}

impl Canvas {
    /// A canvas filled with a vertical gradient from `top` to `bottom`.
    pub(crate) fn gradient(width: usize, height: usize, top: [u8; 3], bottom: [u8; 3]) -> Self {
        let mut px = Vec::with_capacity(width * height);
        for y in 0..height {
            let t = y as f32 / (height.max(2) - 1) as f32;
            let c = lerp_rgb(top, bottom, t);
            px.extend(std::iter::repeat_n(c, width));
        }
        Self {
            width,
            height,
            px,
            wrap_x: false,
            clip: [0, 0, width as i64, height as i64],
        }
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        let w = self.width as i64;
        let x = if self.wrap_x { x.rem_euclid(w) } else { x };
        let [cx0, cy0, cx1, cy1] = self.clip;
        if x >= cx0.max(0) && y >= cy0.max(0) && x < cx1.min(w) && y < cy1.min(self.height as i64) {
            self.px[y as usize * self.width + x as usize] = c;
        }
    }

    /// Fills pixels of the box `[x0, x1) x [y0, y1)` where `inside(px, py)` (pixel-centre
    /// coordinates) is true.
    fn fill(
        &mut self,
        x0: f32,
        y0: f32,
        x1: f32,
        y1: f32,
        c: [u8; 3],
        inside: impl Fn(f32, f32) -> bool,
    ) {
        let (ix0, iy0) = (x0.floor() as i64, (y0.floor() as i64).max(0));
        let (ix1, iy1) = (x1.ceil() as i64, (y1.ceil() as i64).min(self.height as i64));
        for y in iy0..iy1 {
            for x in ix0..ix1 {
                if inside(x as f32 + 0.5, y as f32 + 0.5) {
                    self.put(x, y, c);
                }
            }
        }
    }

    /// A rotated rectangle centred at `(cx, cy)` with half sizes `(hw, hh)` and angle `a`.
    pub(crate) fn rect(&mut self, cx: f32, cy: f32, hw: f32, hh: f32, a: f32, c: [u8; 3]) {
        let (s, co) = a.sin_cos();
        let r = (hw * hw + hh * hh).sqrt();
        self.fill(cx - r, cy - r, cx + r, cy + r, c, |x, y| {
            let (dx, dy) = (x - cx, y - cy);
            let (lx, ly) = (co * dx + s * dy, -s * dx + co * dy);
            lx.abs() <= hw && ly.abs() <= hh
        });
    }

    /// An ellipse centred at `(cx, cy)` with radii `(rx, ry)` and angle `a`.
    pub(crate) fn ellipse(&mut self, cx: f32, cy: f32, rx: f32, ry: f32, a: f32, c: [u8; 3]) {
        let (s, co) = a.sin_cos();
        let r = rx.max(ry);
        self.fill(cx - r, cy - r, cx + r, cy + r, c, |x, y| {
            let (dx, dy) = (x - cx, y - cy);
            let (lx, ly) = (co * dx + s * dy, -s * dx + co * dy);
            (lx / rx).powi(2) + (ly / ry).powi(2) <= 1.0
        });
    }

    /// A triangle with corners `p`.
    pub(crate) fn triangle(&mut self, p: [[f32; 2]; 3], c: [u8; 3]) {
        let xs = [p[0][0], p[1][0], p[2][0]];
        let ys = [p[0][1], p[1][1], p[2][1]];
        let min = |v: [f32; 3]| v[0].min(v[1]).min(v[2]);
        let max = |v: [f32; 3]| v[0].max(v[1]).max(v[2]);
        let e = |a: [f32; 2], b: [f32; 2], x: f32, y: f32| {
            (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0])
        };
        self.fill(min(xs), min(ys), max(xs), max(ys), c, |x, y| {
            let (e0, e1, e2) = (
                e(p[0], p[1], x, y),
                e(p[1], p[2], x, y),
                e(p[2], p[0], x, y),
            );
            (e0 >= 0.0 && e1 >= 0.0 && e2 >= 0.0) || (e0 <= 0.0 && e1 <= 0.0 && e2 <= 0.0)
        });
    }

    /// Adds per-pixel grain of amplitude `amp` (deterministic for `seed`).
    pub(crate) fn grain(&mut self, amp: f32, seed: u64) {
        for (i, p) in self.px.iter_mut().enumerate() {
            let g = crate::rng::gauss(crate::rng::hash3(seed, 77, i as u64)) * amp;
            for c in p.iter_mut() {
                *c = (*c as f32 + g).round().clamp(0.0, 255.0) as u8;
            }
        }
    }

    /// The canvas as an image.
    pub(crate) fn into_image(self) -> Image<[u8; 3]> {
        Image::from_vec(self.width, self.height, self.px).expect("canvas buffer matches size")
    }
}

fn lerp_rgb(a: [u8; 3], b: [u8; 3], t: f32) -> [u8; 3] {
    let mut o = [0u8; 3];
    for c in 0..3 {
        o[c] = (a[c] as f32 + (b[c] as f32 - a[c] as f32) * t).round() as u8;
    }
    o
}

/// A saturated random colour, far from `avoid` (so shapes contrast with their background).
fn contrasting(rng: &mut ChaCha8Rng, avoid: [u8; 3]) -> [u8; 3] {
    loop {
        let c = [rng.random::<u8>(), rng.random::<u8>(), rng.random::<u8>()];
        let d: i32 = (0..3).map(|k| (c[k] as i32 - avoid[k] as i32).abs()).sum();
        if d > 180 {
            return c;
        }
    }
}

/// Fills the region `[x0, x1) x [y0, y1)` of a canvas with a feature-rich random design: a
/// tinted backdrop, rotated rectangles (corners), ellipses (blobs), triangles, checker patches and
/// rows of small "glyph" blocks that look like print. `density` scales the shape count.
pub(crate) fn feature_art(cv: &mut Canvas, region: [f32; 4], seed: u64, density: f32) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let [x0, y0, x1, y1] = region;
    let (w, h) = (x1 - x0, y1 - y0);
    let bg = [
        rng.random_range(40..230u8),
        rng.random_range(40..230u8),
        rng.random_range(40..230u8),
    ];
    cv.rect((x0 + x1) / 2.0, (y0 + y1) / 2.0, w / 2.0, h / 2.0, 0.0, bg);
    let scale = (w * h).sqrt();
    let n = ((w * h) / 1200.0 * density).clamp(8.0, 2000.0) as usize;
    let pick = |rng: &mut ChaCha8Rng| (x0 + rng.random::<f32>() * w, y0 + rng.random::<f32>() * h);
    for k in 0..n {
        let (cx, cy) = pick(&mut rng);
        let c = contrasting(&mut rng, bg);
        let sz = scale * rng.random_range(0.015..0.09f32);
        match k % 6 {
            0 | 1 => {
                let a = if rng.random::<bool>() {
                    0.0
                } else {
                    rng.random_range(0.0..std::f32::consts::PI)
                };
                cv.rect(cx, cy, sz, sz * rng.random_range(0.3..1.0f32), a, c);
            }
            2 | 3 => {
                let a = rng.random_range(0.0..std::f32::consts::PI);
                cv.ellipse(cx, cy, sz, sz * rng.random_range(0.4..1.0f32), a, c);
                if rng.random::<bool>() {
                    cv.ellipse(cx, cy, sz * 0.45, sz * 0.3, a, bg);
                }
            }
            4 => {
                let p = [0, 1, 2].map(|_| {
                    [
                        cx + rng.random_range(-1.5..1.5f32) * sz,
                        cy + rng.random_range(-1.5..1.5f32) * sz,
                    ]
                });
                cv.triangle(p, c);
            }
            _ => {
                // A row of glyph-like blocks (print), or a small checker patch.
                if rng.random::<bool>() {
                    let gh = sz * 0.35;
                    let mut x = cx;
                    for _ in 0..rng.random_range(3..9) {
                        let gw = gh * rng.random_range(0.4..1.0f32);
                        cv.rect(x, cy, gw / 2.0, gh / 2.0, 0.0, c);
                        if rng.random::<bool>() {
                            cv.rect(x, cy - gh * 0.2, gw / 5.0, gh / 5.0, 0.0, bg);
                        }
                        x += gw * 1.4;
                    }
                } else {
                    let cell = sz * 0.4;
                    for i in 0..4 {
                        for j in 0..4 {
                            if (i + j) % 2 == 0 {
                                let (px, py) = (cx + i as f32 * cell, cy + j as f32 * cell);
                                cv.rect(px, py, cell / 2.0, cell / 2.0, 0.0, c);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// A wood-like table top: warm stripes with knots and speckles (repeats seamlessly along x).
pub(crate) fn table_texture(size: usize, seed: u64) -> Image<[u8; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut cv = Canvas::gradient(size, size, [150, 110, 70], [135, 98, 60]);
    cv.wrap_x = true;
    let s = size as f32;
    for _ in 0..60 {
        let y = rng.random::<f32>() * s;
        let c = [
            rng.random_range(95..175u8),
            rng.random_range(65..125u8),
            rng.random_range(35..80u8),
        ];
        cv.rect(
            s / 2.0,
            y,
            s,
            rng.random_range(1.0..6.0f32),
            rng.random_range(-0.02..0.02f32),
            c,
        );
    }
    for _ in 0..40 {
        let (x, y) = (rng.random::<f32>() * s, rng.random::<f32>() * s);
        cv.ellipse(
            x,
            y,
            rng.random_range(4.0..14.0f32),
            rng.random_range(2.0..6.0f32),
            0.0,
            [80, 55, 30],
        );
    }
    for _ in 0..400 {
        let (x, y) = (rng.random::<f32>() * s, rng.random::<f32>() * s);
        let v = rng.random_range(40..230u8);
        cv.rect(x, y, 1.5, 1.5, 0.0, [v, v, v]);
    }
    cv.grain(4.0, seed);
    cv.into_image()
}

/// A wall: light plaster with a few posters (feature-rich rectangles).
pub(crate) fn wall_texture(size: usize, seed: u64) -> Image<[u8; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut cv = Canvas::gradient(size, size, [205, 205, 198], [185, 186, 180]);
    let s = size as f32;
    for k in 0..5 {
        let (w, h) = (
            s * rng.random_range(0.12..0.25f32),
            s * rng.random_range(0.12..0.3f32),
        );
        let (x, y) = (rng.random_range(w..s - w), rng.random_range(h..s - h));
        feature_art(
            &mut cv,
            [x - w / 2.0, y - h / 2.0, x + w / 2.0, y + h / 2.0],
            seed ^ (k + 1),
            0.6,
        );
    }
    cv.grain(3.0, seed);
    cv.into_image()
}

/// Skin-like texture for hand occluders: warm tone with faint blotches.
pub(crate) fn skin_texture(size: usize, seed: u64) -> Image<[u8; 3]> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut cv = Canvas::gradient(size, size, [214, 170, 140], [196, 150, 120]);
    let s = size as f32;
    for _ in 0..30 {
        let (x, y) = (rng.random::<f32>() * s, rng.random::<f32>() * s);
        let r = rng.random_range(2.0..10.0f32);
        cv.ellipse(x, y, r, r * 0.7, 0.3, [190, 140, 115]);
    }
    cv.grain(3.0, seed);
    cv.into_image()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_sampling_interpolates_texel_centres_and_wraps() {
        // 2x1 texture: black | white. Texel centres at u = 0.25 and 0.75.
        let img = Image::from_vec(2, 1, vec![[0u8; 3], [255u8; 3]]).unwrap();
        let t = Texture::from_image(&img);
        assert_eq!(t.levels(), 2);
        assert!((t.sample(0, 0.25, 0.5)[0] - 0.0).abs() < 1e-4);
        assert!((t.sample(0, 0.75, 0.5)[0] - 255.0).abs() < 1e-4);
        assert!((t.sample(0, 0.5, 0.5)[0] - 127.5).abs() < 1e-3);
        // Wrap: u = 0 lies half-way between the last and the first texel.
        assert!((t.sample(0, 0.0, 0.5)[0] - 127.5).abs() < 1e-3);
        assert!((t.sample(0, 1.25, 0.5)[0] - 0.0).abs() < 1e-3);
        // The 1x1 mip holds the mean.
        assert!((t.sample(1, 0.3, 0.3)[0] - 128.0).abs() < 1.0);
        // v runs bottom to top.
        let img = Image::from_vec(1, 2, vec![[10u8; 3], [200u8; 3]]).unwrap();
        let t = Texture::from_image(&img);
        assert!((t.sample(0, 0.5, 0.75)[0] - 10.0).abs() < 1e-3);
        assert!((t.sample(0, 0.5, 0.25)[0] - 200.0).abs() < 1e-3);
    }

    #[test]
    fn procedural_textures_are_deterministic_and_busy() {
        let mut a = Canvas::gradient(256, 256, [0; 3], [0; 3]);
        feature_art(&mut a, [0.0, 0.0, 256.0, 256.0], 5, 1.0);
        let mut b = Canvas::gradient(256, 256, [0; 3], [0; 3]);
        feature_art(&mut b, [0.0, 0.0, 256.0, 256.0], 5, 1.0);
        assert_eq!(a.px, b.px);
        // Many distinct colours and strong gradients: plenty of corners and blobs.
        let mut edges = 0;
        for y in 0..256 {
            for x in 1..256 {
                let (p, q) = (a.px[y * 256 + x], a.px[y * 256 + x - 1]);
                let d: i32 = (0..3).map(|c| (p[c] as i32 - q[c] as i32).abs()).sum();
                edges += (d > 60) as usize;
            }
        }
        // At least 2 % of the pixels sit on a strong edge.
        assert!(edges > 1300, "{edges}");
    }
}
