//! Synthetic GelSlim-like frames with markers at known positions, for tests and benches:
//! a coloured, vignetted background, anti-aliased dark dots (single or GelSlim 3.0 double
//! dots), Gaussian noise. Pixel centres are at integer coordinates, as in the tracker.

/// A small deterministic generator (SplitMix64) with Gaussian samples.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f32 {
        let u1 = self.uniform().max(1e-7);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }
}

/// How synthetic frames look.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthConfig {
    pub width: usize,
    pub height: usize,
    /// Lattice spacing, pixels.
    pub spacing: f32,
    /// Radius of one dot, pixels.
    pub dot_radius: f32,
    /// Distance between the two dots of a double-dot marker (side by side along x); `None`
    /// draws single dots.
    pub double_gap: Option<f32>,
    /// Width of the dots' soft edge, pixels.
    pub edge: f32,
    /// Darkness of a dot's centre (fraction of the background absorbed).
    pub depth: f32,
    /// Gaussian noise per channel, intensity levels (0..255).
    pub noise: f32,
    /// Relative brightness loss at the corners.
    pub vignette: f32,
    /// Coloured lights from three sides (as GelSlim) instead of a grey background.
    pub colored: bool,
    /// Darkness of the right dot of a pair relative to the left one (1 = equal), as uneven
    /// lighting makes them on a real sensor.
    pub pair_ratio: f32,
    pub seed: u64,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            width: 640,
            height: 480,
            spacing: 32.0,
            dot_radius: 3.5,
            double_gap: Some(8.0),
            edge: 0.8,
            depth: 0.75,
            noise: 2.0,
            vignette: 0.35,
            colored: true,
            pair_ratio: 1.0,
            seed: 1,
        }
    }
}

impl SynthConfig {
    /// Half extent (x, y) of one marker, pixels.
    pub fn half_size(&self) -> (f32, f32) {
        let r = self.dot_radius;
        (r + 0.5 * self.double_gap.unwrap_or(0.0), r)
    }

    /// A regular lattice over the image with half a spacing of border.
    pub fn lattice(&self) -> Vec<[f32; 2]> {
        let s = self.spacing;
        let nx = ((self.width as f32 - s) / s).floor() as usize + 1;
        let ny = ((self.height as f32 - s) / s).floor() as usize + 1;
        let ox = 0.5 * (self.width as f32 - 1.0 - (nx - 1) as f32 * s);
        let oy = 0.5 * (self.height as f32 - 1.0 - (ny - 1) as f32 * s);
        let mut v = Vec::with_capacity(nx * ny);
        for r in 0..ny {
            for c in 0..nx {
                v.push([ox + c as f32 * s, oy + r as f32 * s]);
            }
        }
        v
    }

    /// Background colour (0..255 per channel) at a pixel.
    fn background(&self, x: f32, y: f32) -> [f32; 3] {
        let (w, h) = (self.width as f32, self.height as f32);
        let u = x / w - 0.5;
        let v = y / h - 0.5;
        let vig = 1.0 - self.vignette * 2.0 * (u * u + v * v);
        if self.colored {
            // Red from the bottom right, green from the left, blue from the top.
            [
                (120.0 + 90.0 * (0.5 * u + 0.5 * v + 0.5)) * vig,
                (110.0 + 90.0 * (0.5 - u)) * vig,
                (110.0 + 100.0 * (0.5 - v)) * vig,
            ]
        } else {
            [200.0 * vig; 3]
        }
    }

    /// Renders markers at `positions` into `out` (`height * width * 3` bytes, RGB).
    pub fn render(&self, positions: &[[f32; 2]], out: &mut [u8]) {
        let (w, h) = (self.width, self.height);
        assert_eq!(
            out.len(),
            w * h * 3,
            "out must hold height * width * 3 bytes"
        );
        let mut dark = vec![0f32; w * h];
        let r = self.dot_radius;
        let reach = r + 4.0 * self.edge + 1.0;
        let dots: Vec<(f32, f32)> = match self.double_gap {
            Some(g) => vec![(-0.5 * g, 1.0), (0.5 * g, self.pair_ratio)],
            None => vec![(0.0, 1.0)],
        };
        for p in positions {
            for &(dx, contrast) in &dots {
                let (cx, cy) = (p[0] + dx, p[1]);
                let x0 = (cx - reach).floor().max(0.0) as usize;
                let y0 = (cy - reach).floor().max(0.0) as usize;
                let x1 = ((cx + reach).ceil() as isize).min(w as isize - 1);
                let y1 = ((cy + reach).ceil() as isize).min(h as isize - 1);
                if x1 < 0 || y1 < 0 {
                    continue;
                }
                for y in y0..=y1 as usize {
                    for x in x0..=x1 as usize {
                        let d = ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)).sqrt();
                        let a = contrast * self.depth * 0.5 * (1.0 - ((d - r) / self.edge).tanh());
                        let cell = &mut dark[y * w + x];
                        *cell = cell.max(a);
                    }
                }
            }
        }
        let mut rng = Rng::new(self.seed);
        for y in 0..h {
            for x in 0..w {
                let bg = self.background(x as f32, y as f32);
                let a = dark[y * w + x];
                for c in 0..3 {
                    let v = bg[c] * (1.0 - a) + self.noise * rng.normal();
                    out[(y * w + x) * 3 + c] = v.round().clamp(0.0, 255.0) as u8;
                }
            }
        }
    }

    /// Renders a new frame.
    pub fn frame(&self, positions: &[[f32; 2]]) -> Vec<u8> {
        let mut out = vec![0u8; self.width * self.height * 3];
        self.render(positions, &mut out);
        out
    }
}

/// Displacement fields applied to reference positions (pixels).
pub mod fields {
    /// Every marker shifted by `t`.
    pub fn translate(p: &[[f32; 2]], t: [f32; 2]) -> Vec<[f32; 2]> {
        p.iter().map(|q| [q[0] + t[0], q[1] + t[1]]).collect()
    }
    /// Rotation by `theta` (rad, +x toward +y) about `c`.
    pub fn rotate(p: &[[f32; 2]], c: [f32; 2], theta: f32) -> Vec<[f32; 2]> {
        let (s, co) = theta.sin_cos();
        p.iter()
            .map(|q| {
                let d = [q[0] - c[0], q[1] - c[1]];
                [c[0] + co * d[0] - s * d[1], c[1] + s * d[0] + co * d[1]]
            })
            .collect()
    }
    /// Simple shear: x += k * (y - y0).
    pub fn shear(p: &[[f32; 2]], k: f32, y0: f32) -> Vec<[f32; 2]> {
        p.iter().map(|q| [q[0] + k * (q[1] - y0), q[1]]).collect()
    }
    /// A local press at `c`: radial outward motion `a * r * exp(-r^2 / (2 sigma^2)) / sigma`.
    pub fn press(p: &[[f32; 2]], c: [f32; 2], a: f32, sigma: f32) -> Vec<[f32; 2]> {
        p.iter()
            .map(|q| {
                let d = [q[0] - c[0], q[1] - c[1]];
                let r2 = d[0] * d[0] + d[1] * d[1];
                let k = a * (-r2 / (2.0 * sigma * sigma)).exp() / sigma;
                [q[0] + k * d[0], q[1] + k * d[1]]
            })
            .collect()
    }
}
