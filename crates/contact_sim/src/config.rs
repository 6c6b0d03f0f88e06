//! Sensor configuration: one struct holds every parameter of the pad, markers, lights, noise and
//! gel mechanics. Defaults approximate a GelSlim 3.0 (640x480 frames of a 25 x 18.75 mm gel).

/// How each marker is printed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MarkerStyle {
    /// Two dots side by side (GelSlim 3.0); the marker position is the midpoint.
    Double,
    /// One round dot.
    Single,
}

#[derive(Clone, Debug, PartialEq)]
pub struct SensorConfig {
    /// Image size in pixels (width = columns, height = rows).
    pub image_width: usize,
    pub image_height: usize,
    /// Gel sensing area (m): width along image x (columns), height along y (rows).
    pub pad_width: f64,
    pub pad_height: f64,
    /// Elastomer thickness (m); sets the normal stiffness with `gel_modulus`.
    pub gel_thickness: f64,
    /// Radius of curvature of the gel surface (m); 0 means flat.
    pub pad_curvature_radius: f64,
    /// Pixels per cell of the depth/shading grid (divides both image sides).
    pub grid_step: usize,
    /// Pixels per cell of the shear grid (a multiple of `grid_step`).
    pub shear_step: usize,
    /// Marker grid pitch (m).
    pub marker_pitch: f64,
    pub marker_style: MarkerStyle,
    /// Dot radius (px), centre-to-centre spacing of the two dots (px), edge blur (px).
    pub marker_dot_radius: f64,
    pub marker_dot_spacing: f64,
    pub marker_edge: f64,
    /// Fraction of the light a marker absorbs at its centre (0..1).
    pub marker_darkness: f64,
    /// RGB colour (0..1) of each of the three lights.
    pub light_colors: [[f64; 3]; 3],
    /// Gain of each light (intensity levels at full response).
    pub light_gains: [f64; 3],
    /// Direction of each light in the image plane, degrees from +x toward +y (clockwise on screen).
    pub light_azimuth_deg: [f64; 3],
    /// Elevation of the lights above the gel plane (degrees); low = grazing, strong shading.
    pub light_elevation_deg: f64,
    /// Width of each light's spot as a fraction of the image half-diagonal.
    pub light_spread: f64,
    /// Distance of each light's spot centre from the image centre (fraction of half-diagonal).
    pub light_distance: f64,
    /// Ambient RGB (intensity levels).
    pub ambient: [f64; 3],
    /// Vignetting strength: brightness factor (1 - v r^2)^2 with r the normalised radius.
    pub vignette: f64,
    /// Standard deviation of the pixel noise (intensity levels).
    pub noise_std: f64,
    /// Standard deviation (m) of the Gaussian that smooths the indentation before shading: the
    /// elastomer and its membrane round off sharp object edges.
    pub gel_blur: f64,
    /// Multiplies the shading response to surface slopes.
    pub shading_gain: f64,
    /// Largest relative change of a light's contribution that shading can make (soft limit).
    pub shading_limit: f64,
    /// Multiplies the objects' texture relief.
    pub texture_gain: f64,
    /// Coulomb friction coefficient between object and gel.
    pub friction: f64,
    /// Young's modulus of the gel (Pa): pressure = E * depth / thickness (Winkler layer).
    pub gel_modulus: f64,
    /// Ratio of normal to shear stiffness of the layer (E/G = 3 for an incompressible gel).
    pub stiffness_ratio: f64,
    /// Decay length of the shear displacement outside the contact (m).
    pub shear_decay: f64,
    /// Width of the Gaussian that spreads the indentation into the dilation field (m).
    pub dilation_sigma: f64,
    /// Gain of the radial dilation: u = -gain * sigma * grad(G_sigma * depth).
    pub dilation_gain: f64,
    /// A frame counts as slipping when more than this fraction of the contact area slips.
    pub slip_area_fraction: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            image_width: 640,
            image_height: 480,
            pad_width: 0.025,
            pad_height: 0.01875,
            gel_thickness: 0.002,
            pad_curvature_radius: 0.0,
            grid_step: 4,
            shear_step: 16,
            marker_pitch: 0.00125,
            marker_style: MarkerStyle::Double,
            marker_dot_radius: 3.3,
            marker_dot_spacing: 8.5,
            marker_edge: 3.0,
            marker_darkness: 0.8,
            // Lights, ambient and vignette: a non-negative least-squares fit of this model to
            // the real GelSlim 3.0 reference frame (markers removed), see crates/contact_sim/README.md.
            light_colors: [[1.0, 0.34, 0.46], [0.146, 1.0, 0.855], [0.0, 0.336, 1.0]],
            light_gains: [427.0, 404.0, 491.0],
            light_azimuth_deg: [60.0, 170.0, -60.0],
            light_elevation_deg: 35.0,
            light_spread: 0.5,
            light_distance: 1.1,
            ambient: [124.0, 103.0, 114.0],
            vignette: 0.7,
            noise_std: 2.0,
            gel_blur: 0.0005,
            shading_gain: 2.5,
            shading_limit: 0.6,
            texture_gain: 1.0,
            friction: 1.0,
            gel_modulus: 2.0e5,
            stiffness_ratio: 3.0,
            shear_decay: 0.0015,
            dilation_sigma: 0.0015,
            dilation_gain: 0.5,
            slip_area_fraction: 0.5,
        }
    }
}

/// A configuration that cannot be rendered, with the reason.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConfigError(pub String);

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "invalid sensor config: {}", self.0)
    }
}

impl std::error::Error for ConfigError {}

impl SensorConfig {
    /// Metres per pixel (square pixels are required).
    pub fn metres_per_pixel(&self) -> f64 {
        self.pad_width / self.image_width as f64
    }

    /// Checks every parameter; the renderer relies on these.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let err = |s: String| Err(ConfigError(s));
        if self.image_width < 16
            || self.image_height < 16
            || self.image_width > 8192
            || self.image_height > 8192
        {
            return err(format!(
                "image size {}x{} out of range",
                self.image_width, self.image_height
            ));
        }
        if self.grid_step == 0
            || self.image_width % self.grid_step != 0
            || self.image_height % self.grid_step != 0
        {
            return err(format!(
                "grid_step {} must divide the image size",
                self.grid_step
            ));
        }
        if self.shear_step == 0
            || self.shear_step % self.grid_step != 0
            || self.image_width % self.shear_step != 0
            || self.image_height % self.shear_step != 0
        {
            return err(format!(
                "shear_step {} must be a multiple of grid_step and divide the image size",
                self.shear_step
            ));
        }
        let positive = [
            ("pad_width", self.pad_width),
            ("pad_height", self.pad_height),
            ("gel_thickness", self.gel_thickness),
            ("marker_pitch", self.marker_pitch),
            ("marker_dot_radius", self.marker_dot_radius),
            ("marker_edge", self.marker_edge),
            ("light_spread", self.light_spread),
            ("gel_modulus", self.gel_modulus),
            ("stiffness_ratio", self.stiffness_ratio),
            ("shear_decay", self.shear_decay),
            ("dilation_sigma", self.dilation_sigma),
            ("shading_limit", self.shading_limit),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return err(format!("{name} must be finite and > 0, got {v}"));
            }
        }
        let nonneg = [
            ("pad_curvature_radius", self.pad_curvature_radius),
            ("gel_blur", self.gel_blur),
            ("marker_dot_spacing", self.marker_dot_spacing),
            ("noise_std", self.noise_std),
            ("shading_gain", self.shading_gain),
            ("texture_gain", self.texture_gain),
            ("friction", self.friction),
            ("dilation_gain", self.dilation_gain),
            ("vignette", self.vignette),
            ("light_distance", self.light_distance),
            ("light_elevation_deg", self.light_elevation_deg),
        ];
        for (name, v) in nonneg {
            if !(v.is_finite() && v >= 0.0) {
                return err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if !(self.marker_darkness >= 0.0 && self.marker_darkness <= 1.0) {
            return err(format!(
                "marker_darkness must be in [0, 1], got {}",
                self.marker_darkness
            ));
        }
        if !(self.slip_area_fraction >= 0.0 && self.slip_area_fraction <= 1.0) {
            return err(format!(
                "slip_area_fraction must be in [0, 1], got {}",
                self.slip_area_fraction
            ));
        }
        if !(self.light_elevation_deg > 0.0 && self.light_elevation_deg < 90.0) {
            return err(format!(
                "light_elevation_deg must be in (0, 90), got {}",
                self.light_elevation_deg
            ));
        }
        if self.noise_std > 60.0 {
            return err(format!("noise_std must be <= 60, got {}", self.noise_std));
        }
        let ratio =
            self.pad_width / self.image_width as f64 / (self.pad_height / self.image_height as f64);
        if (ratio - 1.0).abs() > 1e-6 {
            return err(format!(
                "pixels must be square: pad_width/image_width ({:.3e}) != pad_height/image_height ({:.3e})",
                self.pad_width / self.image_width as f64,
                self.pad_height / self.image_height as f64
            ));
        }
        let all = self
            .light_colors
            .iter()
            .flatten()
            .chain(self.light_gains.iter())
            .chain(self.light_azimuth_deg.iter())
            .chain(self.ambient.iter());
        for v in all {
            if !v.is_finite() {
                return err(
                    "light_colors, light_gains, light_azimuth_deg and ambient must be finite"
                        .into(),
                );
            }
        }
        Ok(())
    }
}
