//! Reference compositions: target mixtures given in fractions of the frame,
//! so one reference fits any resolution.
//!
//! Contract: a [`Reference`] only exists validated (means inside the frame,
//! positive standard deviations, |correlation| < 1, positive weights). The
//! built-in presets are the TOML files of `config/references/`, compiled in;
//! the TOML format is documented in docs/composition.md.

use crate::error::{CompositionError, finite, in_range};
use crate::gaussian::{Gaussian2, Gmm2, ImageSize};

/// Smallest accepted standard deviation, as a fraction of the frame side.
const MIN_STD_FRACTION: f64 = 1e-4;
/// Largest accepted standard deviation, as a fraction of the frame side.
const MAX_STD_FRACTION: f64 = 10.0;
/// Largest accepted |correlation|.
const MAX_ABS_CORRELATION: f64 = 0.99;

/// Preset names with their TOML text (the canonical name first in each pair).
const PRESETS: &[(&str, &str)] = &[
    (
        "rule-of-thirds-2",
        include_str!("../../../config/references/rule-of-thirds-2.toml"),
    ),
    (
        "thirds-row-3",
        include_str!("../../../config/references/thirds-row-3.toml"),
    ),
    (
        "diagonal-3",
        include_str!("../../../config/references/diagonal-3.toml"),
    ),
    (
        "centred",
        include_str!("../../../config/references/centred.toml"),
    ),
    (
        "golden-ratio-2",
        include_str!("../../../config/references/golden-ratio-2.toml"),
    ),
];

/// Accepted alternative spellings of preset names.
const ALIASES: &[(&str, &str)] = &[("centered", "centred")];

const PRESET_NAMES: &[&str] = &[
    "rule-of-thirds-2",
    "thirds-row-3",
    "diagonal-3",
    "centred",
    "golden-ratio-2",
];

/// One reference component, in fractions of the frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceComponent {
    /// Relative weight (normalised when converted to pixels).
    pub weight: f64,
    /// Mean as (x / width, y / height).
    pub mean_frac: [f64; 2],
    /// Covariance in fraction units: [[σx², ρσxσy], [ρσxσy, σy²]] with σx in widths, σy in heights.
    pub cov_frac2: [[f64; 2]; 2],
}

/// A reference composition Q.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    name: String,
    description: String,
    components: Vec<ReferenceComponent>,
}

#[derive(Debug, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
struct ReferenceFile {
    name: String,
    #[serde(default)]
    description: String,
    component: Vec<ComponentFile>,
}

#[derive(Debug, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
struct ComponentFile {
    #[serde(default = "one")]
    weight: f64,
    mean: [f64; 2],
    std: [f64; 2],
    #[serde(default)]
    correlation: f64,
}

fn one() -> f64 {
    1.0
}

impl Reference {
    /// Parses and validates a reference TOML document.
    pub fn from_toml_str(text: &str) -> Result<Self, CompositionError> {
        let file: ReferenceFile =
            toml::from_str(text).map_err(|e| CompositionError::ReferenceToml {
                // toml's message spans several lines (it quotes the source); keep one.
                message: e.to_string().lines().collect::<Vec<_>>().join(" "),
            })?;
        let mut components = Vec::with_capacity(file.component.len());
        for (i, c) in file.component.iter().enumerate() {
            let field = |what: &str| format!("component[{i}].{what}");
            for axis in 0..2 {
                in_range(
                    || field(&format!("std[{axis}]")),
                    c.std[axis],
                    MIN_STD_FRACTION,
                    MAX_STD_FRACTION,
                )?;
            }
            in_range(
                || field("correlation"),
                c.correlation,
                -MAX_ABS_CORRELATION,
                MAX_ABS_CORRELATION,
            )?;
            let off = c.correlation * c.std[0] * c.std[1];
            components.push(ReferenceComponent {
                weight: c.weight,
                mean_frac: c.mean,
                cov_frac2: [[c.std[0] * c.std[0], off], [off, c.std[1] * c.std[1]]],
            });
        }
        Self::new(file.name, file.description, components)
    }

    /// Builds a reference from components in fractions of the frame, validating them.
    pub fn new(
        name: String,
        description: String,
        components: Vec<ReferenceComponent>,
    ) -> Result<Self, CompositionError> {
        if components.is_empty() {
            return Err(CompositionError::EmptyMixture {
                field: "component".into(),
            });
        }
        for (i, c) in components.iter().enumerate() {
            let field = |what: &str| format!("component[{i}].{what}");
            let w = finite(|| field("weight"), c.weight)?;
            if w <= 0.0 {
                return Err(CompositionError::BadWeight {
                    field: field("weight"),
                    value: w,
                });
            }
            for axis in 0..2 {
                in_range(
                    || field(&format!("mean[{axis}]")),
                    c.mean_frac[axis],
                    0.0,
                    1.0,
                )?;
            }
            let [[a, b], [b2, d]] = c.cov_frac2;
            for (value, at) in [(a, "[0][0]"), (d, "[1][1]")] {
                in_range(
                    || field(&format!("cov{at}")),
                    value,
                    MIN_STD_FRACTION * MIN_STD_FRACTION,
                    MAX_STD_FRACTION * MAX_STD_FRACTION,
                )?;
            }
            finite(|| field("cov[0][1]"), b)?;
            finite(|| field("cov[1][0]"), b2)?;
            let limit = MAX_ABS_CORRELATION * (a * d).sqrt();
            if b != b2 || b.abs() > limit {
                return Err(CompositionError::NotPositiveDefinite {
                    field: field("cov"),
                    reason: format!(
                        "needs equal off-diagonal terms with |correlation| ≤ {MAX_ABS_CORRELATION}"
                    ),
                });
            }
        }
        Ok(Self {
            name,
            description,
            components,
        })
    }

    /// Builds a reference from a pixel-space mixture of an image of size `image`
    /// (the CLI's `"reference"` override). Means must lie inside the image.
    pub fn from_pixels(
        name: &str,
        mixture: &Gmm2,
        image: ImageSize,
    ) -> Result<Self, CompositionError> {
        image.validate()?;
        let (w, h) = (image.width_px, image.height_px);
        let components = mixture
            .components()
            .iter()
            .map(|g| ReferenceComponent {
                weight: g.weight,
                mean_frac: [g.mean_px[0] / w, g.mean_px[1] / h],
                cov_frac2: [
                    [g.cov_px2[0][0] / (w * w), g.cov_px2[0][1] / (w * h)],
                    [g.cov_px2[1][0] / (w * h), g.cov_px2[1][1] / (h * h)],
                ],
            })
            .collect();
        Self::new(name.into(), String::new(), components)
    }

    /// A built-in preset by name (see [`Reference::preset_names`]; `centered` is accepted for `centred`).
    pub fn preset(name: &str) -> Result<Self, CompositionError> {
        let canonical = ALIASES
            .iter()
            .find(|(alias, _)| *alias == name)
            .map_or(name, |(_, target)| target);
        let (_, text) = PRESETS
            .iter()
            .find(|(n, _)| *n == canonical)
            .ok_or_else(|| CompositionError::UnknownPreset {
                name: name.into(),
                known: PRESET_NAMES.join(", "),
            })?;
        Self::from_toml_str(text)
    }

    /// The reference as the TOML document [`Reference::from_toml_str`] reads
    /// (std and correlation from the covariance; parsing it back gives this
    /// reference to rounding).
    pub fn to_toml_string(&self) -> Result<String, CompositionError> {
        let file = ReferenceFile {
            name: self.name.clone(),
            description: self.description.clone(),
            component: self
                .components
                .iter()
                .map(|c| {
                    let std = [c.cov_frac2[0][0].sqrt(), c.cov_frac2[1][1].sqrt()];
                    ComponentFile {
                        weight: c.weight,
                        mean: c.mean_frac,
                        std,
                        correlation: c.cov_frac2[0][1] / (std[0] * std[1]),
                    }
                })
                .collect(),
        };
        toml::to_string(&file).map_err(|e| CompositionError::ReferenceToml {
            message: e.to_string(),
        })
    }

    /// The canonical names of the built-in presets.
    pub fn preset_names() -> &'static [&'static str] {
        PRESET_NAMES
    }

    /// The reference's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Its one-line description (may be empty).
    pub fn description(&self) -> &str {
        &self.description
    }

    /// The components in fractions of the frame.
    pub fn components(&self) -> &[ReferenceComponent] {
        &self.components
    }

    /// The reference as a pixel mixture for an image of size `image`:
    /// μ_px = (fx·W, fy·H), Σ_px = S Σ_frac S with S = diag(W, H).
    pub fn to_pixels(&self, image: ImageSize) -> Result<Gmm2, CompositionError> {
        image.validate()?;
        let (w, h) = (image.width_px, image.height_px);
        let components = self
            .components
            .iter()
            .map(|c| Gaussian2 {
                weight: c.weight,
                mean_px: [c.mean_frac[0] * w, c.mean_frac[1] * h],
                cov_px2: [
                    [c.cov_frac2[0][0] * w * w, c.cov_frac2[0][1] * w * h],
                    [c.cov_frac2[1][0] * w * h, c.cov_frac2[1][1] * h * h],
                ],
            })
            .collect();
        Gmm2::new_named(components, "reference")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(256))]

        #[test]
        fn arbitrary_text_never_panics(text in "\\PC{0,200}") {
            let _ = Reference::from_toml_str(&text);
        }

        #[test]
        fn arbitrary_numbers_validate_or_fail_cleanly(
            mean in prop::array::uniform2(-2.0f64..3.0),
            std in prop::array::uniform2(-0.5f64..2.0),
            correlation in -1.5f64..1.5,
            weight in -1.0f64..5.0,
        ) {
            let text = format!(
                "name = \"p\"\n[[component]]\nweight = {weight:?}\nmean = [{:?}, {:?}]\n\
                 std = [{:?}, {:?}]\ncorrelation = {correlation:?}\n",
                mean[0], mean[1], std[0], std[1]
            );
            let valid = weight > 0.0
                && mean.iter().all(|m| (0.0..=1.0).contains(m))
                && std.iter().all(|s| (MIN_STD_FRACTION..=MAX_STD_FRACTION).contains(s))
                && correlation.abs() <= MAX_ABS_CORRELATION;
            match Reference::from_toml_str(&text) {
                Ok(r) => {
                    prop_assert!(valid, "accepted {}", text);
                    let image = ImageSize { width_px: 640.0, height_px: 480.0 };
                    prop_assert!(r.to_pixels(image).is_ok());
                }
                Err(e) => {
                    prop_assert!(!valid, "rejected {}: {}", text, e);
                    prop_assert!(e.to_string().contains("component[0]"), "{}", e);
                }
            }
        }
    }

    #[test]
    fn a_written_reference_reads_back() {
        let image = ImageSize {
            width_px: 856.0,
            height_px: 480.0,
        };
        let mixture = Gmm2::new_named(
            vec![
                Gaussian2 {
                    weight: 0.3,
                    mean_px: [200.0, 300.0],
                    cov_px2: [[400.0, 120.0], [120.0, 2500.0]],
                },
                Gaussian2 {
                    weight: 0.7,
                    mean_px: [600.5, 310.25],
                    cov_px2: [[900.0, -300.0], [-300.0, 3600.0]],
                },
            ],
            "photo",
        )
        .unwrap();
        let written = Reference::from_pixels("from-photo", &mixture, image).unwrap();
        let text = written.to_toml_string().unwrap();
        let read = Reference::from_toml_str(&text).unwrap();
        assert_eq!(read.name(), "from-photo");
        let (a, b) = (
            written.to_pixels(image).unwrap(),
            read.to_pixels(image).unwrap(),
        );
        for (x, y) in a.components().iter().zip(b.components()) {
            assert!((x.weight - y.weight).abs() < 1e-12, "{text}");
            for i in 0..2 {
                assert!((x.mean_px[i] - y.mean_px[i]).abs() < 1e-9, "{text}");
                for j in 0..2 {
                    assert!((x.cov_px2[i][j] - y.cov_px2[i][j]).abs() < 1e-6, "{text}");
                }
            }
        }
    }

    #[test]
    fn every_preset_parses_and_aliases_resolve() {
        assert_eq!(Reference::preset_names().len(), PRESETS.len());
        for name in Reference::preset_names() {
            let r = Reference::preset(name).unwrap();
            assert_eq!(r.name(), *name);
        }
        assert_eq!(
            Reference::preset("centered").unwrap(),
            Reference::preset("centred").unwrap()
        );
        let e = Reference::preset("nope").unwrap_err();
        assert!(e.to_string().contains("rule-of-thirds-2"), "{e}");
    }

    #[test]
    fn rule_of_thirds_lands_on_the_lower_third_points() {
        let image = ImageSize {
            width_px: 1200.0,
            height_px: 900.0,
        };
        let q = Reference::preset("rule-of-thirds-2")
            .unwrap()
            .to_pixels(image)
            .unwrap();
        let c = q.components();
        assert_eq!(c.len(), 2);
        assert!((c[0].mean_px[0] - 400.0).abs() < 1e-9);
        assert!((c[1].mean_px[0] - 800.0).abs() < 1e-9);
        assert!((c[0].mean_px[1] - 600.0).abs() < 1e-9);
        assert!((c[0].cov_px2[0][0] - (0.04f64 * 1200.0).powi(2)).abs() < 1e-6);
        assert!((c[0].cov_px2[1][1] - (0.125f64 * 900.0).powi(2)).abs() < 1e-6);
        assert_eq!(c[0].weight, 0.5);
    }

    #[test]
    fn toml_errors_name_the_field() {
        let unknown =
            "name = \"x\"\n[[component]]\nmean = [0.5, 0.5]\nstd = [0.1, 0.1]\ncolour = 3\n";
        let e = Reference::from_toml_str(unknown).unwrap_err();
        assert!(e.to_string().contains("colour"), "{e}");
        let outside = "name = \"x\"\n[[component]]\nmean = [1.5, 0.5]\nstd = [0.1, 0.1]\n";
        let e = Reference::from_toml_str(outside).unwrap_err();
        assert!(e.to_string().contains("component[0].mean[0]"), "{e}");
        let zero_std = "name = \"x\"\n[[component]]\nmean = [0.5, 0.5]\nstd = [0.0, 0.1]\n";
        let e = Reference::from_toml_str(zero_std).unwrap_err();
        assert!(e.to_string().contains("component[0].std[0]"), "{e}");
        let nan = "name = \"x\"\n[[component]]\nmean = [nan, 0.5]\nstd = [0.1, 0.1]\n";
        let e = Reference::from_toml_str(nan).unwrap_err();
        assert!(e.to_string().contains("component[0].mean[0]"), "{e}");
        let broken = "name = \"x\"\n[[component]\n";
        assert!(matches!(
            Reference::from_toml_str(broken),
            Err(CompositionError::ReferenceToml { .. })
        ));
        let empty = "name = \"x\"\ncomponent = []\n";
        assert!(Reference::from_toml_str(empty).is_err());
    }

    #[test]
    fn pixels_round_trip() {
        let image = ImageSize {
            width_px: 640.0,
            height_px: 360.0,
        };
        let r = Reference::preset("diagonal-3").unwrap();
        let px = r.to_pixels(image).unwrap();
        let back = Reference::from_pixels("diagonal-3", &px, image).unwrap();
        let px2 = back.to_pixels(image).unwrap();
        for (a, b) in px.components().iter().zip(px2.components()) {
            assert!((a.mean_px[0] - b.mean_px[0]).abs() < 1e-9);
            assert!((a.cov_px2[1][1] - b.cov_px2[1][1]).abs() < 1e-6);
            assert!((a.weight - b.weight).abs() < 1e-12);
        }
    }
}
