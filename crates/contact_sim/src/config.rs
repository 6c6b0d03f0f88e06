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

impl MarkerStyle {
    /// The style's name: `"double"` or `"single"`.
    pub fn name(self) -> &'static str {
        match self {
            MarkerStyle::Double => "double",
            MarkerStyle::Single => "single",
        }
    }

    /// The style of a name ([`MarkerStyle::name`]); `None` for any other string.
    pub fn from_name(name: &str) -> Option<MarkerStyle> {
        match name {
            "double" => Some(MarkerStyle::Double),
            "single" => Some(MarkerStyle::Single),
            _ => None,
        }
    }
}

/// The kind of a sensor parameter: which [`FieldValue`] it holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FieldKind {
    /// A count (pixels, steps).
    Count,
    /// A number.
    Number,
    /// Three numbers (one per light, or an RGB triple).
    Triple,
    /// Three RGB triples, one per light.
    Triples,
    /// A [`MarkerStyle`].
    Style,
}

/// The value of one sensor parameter, by kind: what [`SensorConfig::fields`] gives and
/// [`SensorConfig::set`] takes, so that a caller converts every parameter from one list.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FieldValue {
    Count(usize),
    Number(f64),
    Triple([f64; 3]),
    Triples([[f64; 3]; 3]),
    Style(MarkerStyle),
}

/// A type of sensor parameter: its kind and its conversion to and from a [`FieldValue`].
trait Field: Sized {
    const KIND: FieldKind;
    fn to_value(&self) -> FieldValue;
    fn from_value(v: FieldValue) -> Option<Self>;
}

macro_rules! field_types {
    ($($ty:ty => $kind:ident),* $(,)?) => {$(
        impl Field for $ty {
            const KIND: FieldKind = FieldKind::$kind;
            fn to_value(&self) -> FieldValue {
                FieldValue::$kind(*self)
            }
            fn from_value(v: FieldValue) -> Option<Self> {
                match v {
                    FieldValue::$kind(x) => Some(x),
                    _ => None,
                }
            }
        }
    )*};
}

field_types!(
    usize => Count,
    f64 => Number,
    [f64; 3] => Triple,
    [[f64; 3]; 3] => Triples,
    MarkerStyle => Style,
);

/// Declares [`SensorConfig`] from one list of `name: type = default` fields: the struct, its
/// `Default`, and the table of its fields ([`SensorConfig::FIELDS`], [`SensorConfig::fields`],
/// [`SensorConfig::set`]), so that a parameter is added in one place.
macro_rules! sensor_config {
    (
        $(#[$meta:meta])*
        pub struct SensorConfig {
            $($(#[$fmeta:meta])* $field:ident: $ty:ty = $default:expr,)*
        }
    ) => {
        $(#[$meta])*
        pub struct SensorConfig {
            $($(#[$fmeta])* pub $field: $ty,)*
        }

        impl Default for SensorConfig {
            fn default() -> Self {
                SensorConfig {
                    $($field: $default,)*
                }
            }
        }

        impl SensorConfig {
            /// Every parameter's name and kind, in declaration order.
            pub const FIELDS: &'static [(&'static str, FieldKind)] =
                &[$((stringify!($field), <$ty as Field>::KIND),)*];

            /// Every parameter's name and value, in declaration order.
            pub fn fields(&self) -> Vec<(&'static str, FieldValue)> {
                vec![$((stringify!($field), Field::to_value(&self.$field)),)*]
            }

            /// Sets the parameter `name` to `value` ([`SensorConfig::validate`] checks its
            /// range); an error for an unknown name or a value of another kind.
            pub fn set(&mut self, name: &str, value: FieldValue) -> Result<(), ConfigError> {
                match name {
                    $(stringify!($field) => {
                        self.$field = Field::from_value(value).ok_or_else(|| {
                            ConfigError(format!(
                                "{name} takes a {:?} value, got {value:?}",
                                <$ty as Field>::KIND
                            ))
                        })?;
                    })*
                    _ => return Err(ConfigError(format!("unknown parameter {name:?}"))),
                }
                Ok(())
            }
        }
    };
}

sensor_config! {
    /// Every parameter of the sensor, with its default; [`SensorConfig::FIELDS`] lists them by
    /// name and kind.
    #[derive(Clone, Debug, PartialEq)]
    pub struct SensorConfig {
        /// Image size in pixels (width = columns, height = rows).
        image_width: usize = 640,
        image_height: usize = 480,
        /// Gel sensing area (m): width along image x (columns), height along y (rows).
        pad_width: f64 = 0.025,
        pad_height: f64 = 0.01875,
        /// Elastomer thickness (m); sets the normal stiffness with `gel_modulus`.
        gel_thickness: f64 = 0.002,
        /// Radius of curvature of the gel surface (m); 0 means flat.
        pad_curvature_radius: f64 = 0.0,
        /// Pixels per cell of the depth/shading grid (divides both image sides).
        grid_step: usize = 4,
        /// Pixels per cell of the shear grid (a multiple of `grid_step`).
        shear_step: usize = 16,
        /// Marker grid pitch (m).
        marker_pitch: f64 = 0.00125,
        marker_style: MarkerStyle = MarkerStyle::Double,
        /// Dot radius (px), centre-to-centre spacing of the two dots (px), edge blur (px).
        marker_dot_radius: f64 = 3.3,
        marker_dot_spacing: f64 = 8.5,
        marker_edge: f64 = 3.0,
        /// Fraction of the light a marker absorbs at its centre (0..1).
        marker_darkness: f64 = 0.8,
        // Lights, ambient and vignette: a non-negative least-squares fit of this model to the
        // real GelSlim 3.0 reference frame (markers removed), see crates/contact_sim/README.md.
        /// RGB colour (0..1) of each of the three lights.
        light_colors: [[f64; 3]; 3] =
            [[1.0, 0.34, 0.46], [0.146, 1.0, 0.855], [0.0, 0.336, 1.0]],
        /// Gain of each light (intensity levels at full response).
        light_gains: [f64; 3] = [427.0, 404.0, 491.0],
        /// Direction of each light in the image plane, degrees from +x toward +y (clockwise on
        /// screen).
        light_azimuth_deg: [f64; 3] = [60.0, 170.0, -60.0],
        /// Elevation of the lights above the gel plane (degrees); low = grazing, strong shading.
        light_elevation_deg: f64 = 35.0,
        /// Width of each light's spot as a fraction of the image half-diagonal.
        light_spread: f64 = 0.5,
        /// Distance of each light's spot centre from the image centre (fraction of half-diagonal).
        light_distance: f64 = 1.1,
        /// Ambient RGB (intensity levels).
        ambient: [f64; 3] = [124.0, 103.0, 114.0],
        /// Vignetting strength: brightness factor (1 - v r^2)^2 with r the normalised radius.
        vignette: f64 = 0.7,
        /// Standard deviation of the pixel noise (intensity levels).
        noise_std: f64 = 2.0,
        /// Standard deviation (m) of the Gaussian that smooths the indentation before shading: the
        /// elastomer and its membrane round off sharp object edges.
        gel_blur: f64 = 0.0005,
        /// Multiplies the shading response to surface slopes.
        shading_gain: f64 = 2.5,
        /// Largest relative change of a light's contribution that shading can make (soft limit).
        shading_limit: f64 = 0.6,
        /// Multiplies the objects' texture relief.
        texture_gain: f64 = 1.0,
        /// Coulomb friction coefficient between object and gel.
        friction: f64 = 1.0,
        /// Young's modulus of the gel (Pa): pressure = E * depth / thickness (Winkler layer).
        gel_modulus: f64 = 2.0e5,
        /// Ratio of normal to shear stiffness of the layer (E/G = 3 for an incompressible gel).
        stiffness_ratio: f64 = 3.0,
        /// Decay length of the shear displacement outside the contact (m).
        shear_decay: f64 = 0.0015,
        /// Width of the Gaussian that spreads the indentation into the dilation field (m).
        dilation_sigma: f64 = 0.0015,
        /// Gain of the radial dilation: u = -gain * sigma * grad(G_sigma * depth).
        dilation_gain: f64 = 0.5,
        /// A frame counts as slipping when more than this fraction of the contact area slips.
        slip_area_fraction: f64 = 0.5,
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
    /// The kind of the parameter `name`; `None` for an unknown name.
    pub fn field_kind(name: &str) -> Option<FieldKind> {
        Self::FIELDS
            .iter()
            .find(|(n, _)| *n == name)
            .map(|&(_, k)| k)
    }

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

#[cfg(test)]
mod tests {
    use super::*;

    /// A config with every parameter off its default, written out field by field.
    fn all_changed() -> SensorConfig {
        SensorConfig {
            image_width: 320,
            image_height: 240,
            pad_width: 0.02,
            pad_height: 0.015,
            gel_thickness: 0.003,
            pad_curvature_radius: 0.1,
            grid_step: 8,
            shear_step: 32,
            marker_pitch: 0.001,
            marker_style: MarkerStyle::Single,
            marker_dot_radius: 2.0,
            marker_dot_spacing: 6.0,
            marker_edge: 1.5,
            marker_darkness: 0.5,
            light_colors: [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6], [0.7, 0.8, 0.9]],
            light_gains: [1.0, 2.0, 3.0],
            light_azimuth_deg: [10.0, 20.0, 30.0],
            light_elevation_deg: 40.0,
            light_spread: 0.4,
            light_distance: 0.9,
            ambient: [10.0, 20.0, 30.0],
            vignette: 0.3,
            noise_std: 1.0,
            gel_blur: 0.001,
            shading_gain: 1.5,
            shading_limit: 0.4,
            texture_gain: 0.5,
            friction: 0.7,
            gel_modulus: 1.0e5,
            stiffness_ratio: 2.5,
            shear_decay: 0.002,
            dilation_sigma: 0.002,
            dilation_gain: 0.25,
            slip_area_fraction: 0.3,
        }
    }

    /// The field table reaches every field: a default config set from another config's
    /// values, field by field, is that config; names are unique and kinds match the values.
    #[test]
    fn the_field_table_covers_every_field() {
        let want = all_changed();
        let mut got = SensorConfig::default();
        assert_ne!(got, want);
        let values = want.fields();
        assert_eq!(values.len(), SensorConfig::FIELDS.len());
        for ((name, v), &(n, kind)) in values.iter().zip(SensorConfig::FIELDS) {
            assert_eq!(*name, n);
            assert_eq!(SensorConfig::field_kind(name), Some(kind));
            got.set(name, *v).unwrap();
        }
        assert_eq!(got, want);
        let mut names: Vec<&str> = SensorConfig::FIELDS.iter().map(|f| f.0).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), SensorConfig::FIELDS.len());
    }

    #[test]
    fn set_rejects_unknown_names_and_other_kinds() {
        let mut c = SensorConfig::default();
        assert!(c.set("no_such_field", FieldValue::Number(1.0)).is_err());
        assert!(c.set("image_width", FieldValue::Number(1.0)).is_err());
        assert!(c.set("marker_style", FieldValue::Count(1)).is_err());
        assert_eq!(c, SensorConfig::default());
        assert_eq!(SensorConfig::field_kind("no_such_field"), None);
        for s in [MarkerStyle::Double, MarkerStyle::Single] {
            assert_eq!(MarkerStyle::from_name(s.name()), Some(s));
        }
        assert_eq!(MarkerStyle::from_name("triple"), None);
    }
}
