//! Darknet model files without OpenCV: the cfg parser that computes each
//! convolutional layer's parameter shapes (so a weights file can be checked
//! against its cfg before OpenCV loads it — OpenCV accepts truncated weights
//! silently), and the weights encoder the tests and benches use to build
//! networks.
//!
//! Weights format: a header `i32 major, i32 minor, i32 revision`, then the
//! images seen as `u64` when `major*10 + minor >= 2` (and both < 1000) or as
//! `u32` otherwise; then, for each `[convolutional]` section in order,
//! `biases[filters]`, with `batch_normalize=1` also `scales[filters]`,
//! `rolling_mean[filters]`, `rolling_variance[filters]`, then
//! `weights[filters · in_channels/groups · size²]`, all little-endian `f32`.

use std::io::Read;
use std::path::{Path, PathBuf};

use crate::error::PerceptionError;

/// The most float32 parameters a cfg may declare: YOLOv3 has 62 M, so 2³² (a 16 GiB
/// weights file) is far above any real network, and it keeps every byte count derived
/// from a parsed cfg (`20 + 4 · parameters`) from overflowing.
pub const MAX_PARAMETERS: u64 = 1 << 32;

/// One `[convolutional]` layer's parameter shapes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvShape {
    /// Index among all layers (sections after `[net]`), as darknet counts them.
    pub layer: usize,
    pub filters: usize,
    pub in_channels: usize,
    pub size: usize,
    pub groups: usize,
    pub batch_normalize: bool,
}

impl ConvShape {
    pub fn kernel_len(&self) -> usize {
        self.filters * (self.in_channels / self.groups) * self.size * self.size
    }

    /// float32 values this layer reads from the weights file.
    pub fn parameter_count(&self) -> usize {
        let per_filter = if self.batch_normalize { 4 } else { 1 };
        self.filters * per_filter + self.kernel_len()
    }

    /// [`Self::parameter_count`], or `None` where it overflows (shapes from an untrusted cfg).
    fn checked_parameter_count(&self) -> Option<usize> {
        let per_filter = if self.batch_normalize { 4 } else { 1 };
        let kernel = self
            .filters
            .checked_mul(self.in_channels / self.groups)?
            .checked_mul(self.size)?
            .checked_mul(self.size)?;
        self.filters.checked_mul(per_filter)?.checked_add(kernel)
    }
}

/// What the tests and benches need to know about a parsed cfg.
#[derive(Debug, Clone, PartialEq)]
pub struct DarknetCfg {
    pub input_width_px: usize,
    pub input_height_px: usize,
    pub input_channels: usize,
    pub convolutions: Vec<ConvShape>,
    /// `classes` of the `[yolo]`/`[region]` layers; all must agree.
    pub classes: Option<usize>,
}

struct Section {
    kind: String,
    line: usize,
    params: Vec<(String, String, usize)>,
}

fn parse_sections(text: &str, path: &Path) -> Result<Vec<Section>, PerceptionError> {
    let err = |line: usize, reason: String| PerceptionError::DarknetCfg {
        path: path.to_owned(),
        line,
        reason,
    };
    let mut sections: Vec<Section> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let content = raw.split(['#', ';']).next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        if let Some(rest) = content.strip_prefix('[') {
            let kind = rest
                .strip_suffix(']')
                .ok_or_else(|| err(line, format!("section header `{content}` lacks `]`")))?;
            sections.push(Section {
                kind: kind.trim().to_owned(),
                line,
                params: Vec::new(),
            });
        } else {
            let (key, value) = content.split_once('=').ok_or_else(|| {
                err(
                    line,
                    format!("`{content}` is neither `[section]` nor `key=value`"),
                )
            })?;
            let section = sections
                .last_mut()
                .ok_or_else(|| err(line, format!("`{content}` comes before any section")))?;
            section
                .params
                .push((key.trim().to_owned(), value.trim().to_owned(), line));
        }
    }
    Ok(sections)
}

impl Section {
    fn get(&self, key: &str) -> Option<(&str, usize)> {
        self.params
            .iter()
            .rev()
            .find(|(k, _, _)| k == key)
            .map(|(_, v, l)| (v.as_str(), *l))
    }

    fn usize_or(&self, key: &str, default: usize, path: &Path) -> Result<usize, PerceptionError> {
        match self.get(key) {
            None => Ok(default),
            Some((v, line)) => v.parse::<usize>().map_err(|_| PerceptionError::DarknetCfg {
                path: path.to_owned(),
                line,
                reason: format!(
                    "[{}] {key} = `{v}` is not a non-negative integer",
                    self.kind
                ),
            }),
        }
    }
}

/// The layers after `[net]`, walked in order: each layer's output channels (for
/// `[route]` and `[shortcut]`), the convolutions' shapes, the parameter total and the
/// classes the detection layers agree on.
struct LayerWalk<'a> {
    path: &'a Path,
    input_channels: usize,
    /// Output channels of every layer so far.
    out_channels: Vec<usize>,
    convolutions: Vec<ConvShape>,
    parameters: u64,
    classes: Option<usize>,
}

impl LayerWalk<'_> {
    fn err(&self, line: usize, reason: String) -> PerceptionError {
        PerceptionError::DarknetCfg {
            path: self.path.to_owned(),
            line,
            reason,
        }
    }

    /// A `[route]`/`[shortcut]` reference (relative if negative) as an earlier layer's
    /// index.
    fn resolve(
        &self,
        index: usize,
        s: &Section,
        raw: &str,
        line: usize,
    ) -> Result<usize, PerceptionError> {
        let rel: i64 = raw.trim().parse().map_err(|_| {
            self.err(
                line,
                format!("[{}] layer reference `{raw}` is not an integer", s.kind),
            )
        })?;
        let abs = if rel < 0 { index as i64 + rel } else { rel };
        if abs < 0 || abs >= index as i64 {
            return Err(self.err(
                line,
                format!("[{}] refers to layer {abs}, outside 0..{index}", s.kind),
            ));
        }
        Ok(abs as usize)
    }

    /// Layer `index`'s output channels.
    fn layer(&mut self, index: usize, s: &Section) -> Result<usize, PerceptionError> {
        let path = self.path;
        let prev = self
            .out_channels
            .last()
            .copied()
            .unwrap_or(self.input_channels);
        match s.kind.as_str() {
            "convolutional" => self.convolutional(index, s, prev),
            "maxpool" | "upsample" | "dropout" | "softmax" => Ok(prev),
            "reorg" => {
                let stride = s.usize_or("stride", 2, path)?;
                prev.checked_mul(stride)
                    .and_then(|c| c.checked_mul(stride))
                    .ok_or_else(|| {
                        self.err(
                            s.line,
                            format!("[reorg] stride={stride} on {prev} channels overflows"),
                        )
                    })
            }
            "yolo" | "region" => {
                let c = s.usize_or("classes", 20, path)?;
                if c == 0 {
                    return Err(self.err(s.line, format!("[{}] classes must be positive", s.kind)));
                }
                if let Some(seen) = self.classes
                    && seen != c
                {
                    return Err(self.err(
                        s.line,
                        format!("[{}] classes={c}, an earlier layer said {seen}", s.kind),
                    ));
                }
                self.classes = Some(c);
                Ok(prev)
            }
            "shortcut" => {
                let (raw, line) = s
                    .get("from")
                    .ok_or_else(|| self.err(s.line, "[shortcut] needs `from`".to_owned()))?;
                self.resolve(index, s, raw, line)?;
                Ok(prev)
            }
            "route" => {
                let (raw, line) = s
                    .get("layers")
                    .ok_or_else(|| self.err(s.line, "[route] needs `layers`".to_owned()))?;
                let mut sum: usize = 0;
                for part in raw.split(',') {
                    sum = sum
                        .checked_add(self.out_channels[self.resolve(index, s, part, line)?])
                        .ok_or_else(|| {
                            self.err(line, format!("[route] layers={raw}: channels overflow"))
                        })?;
                }
                let groups = s.usize_or("groups", 1, path)?;
                if groups == 0 || !sum.is_multiple_of(groups) {
                    return Err(self.err(
                        s.line,
                        format!("[route] groups={groups} does not divide {sum} channels"),
                    ));
                }
                Ok(sum / groups)
            }
            other => Err(self.err(s.line, format!("layer type [{other}] is not supported"))),
        }
    }

    /// A `[convolutional]` layer on `prev` channels: its shape, counted against
    /// `MAX_PARAMETERS`.
    fn convolutional(
        &mut self,
        index: usize,
        s: &Section,
        prev: usize,
    ) -> Result<usize, PerceptionError> {
        let path = self.path;
        let filters = s.usize_or("filters", 1, path)?;
        let size = s.usize_or("size", 1, path)?;
        let groups = s.usize_or("groups", 1, path)?;
        if filters == 0 || size == 0 || groups == 0 || !prev.is_multiple_of(groups) {
            return Err(self.err(
                s.line,
                format!(
                    "[convolutional] filters={filters} size={size} groups={groups} on {prev} channels"
                ),
            ));
        }
        let shape = ConvShape {
            layer: index,
            filters,
            in_channels: prev,
            size,
            groups,
            batch_normalize: s.usize_or("batch_normalize", 0, path)? != 0,
        };
        self.parameters = shape
            .checked_parameter_count()
            .and_then(|n| self.parameters.checked_add(n as u64))
            .filter(|&total| total <= MAX_PARAMETERS)
            .ok_or_else(|| {
                self.err(
                    s.line,
                    format!(
                        "[convolutional] filters={filters} size={size} groups={groups} on {prev} channels: the network would exceed {MAX_PARAMETERS} parameters"
                    ),
                )
            })?;
        self.convolutions.push(shape);
        Ok(filters)
    }
}

impl DarknetCfg {
    /// Parses a cfg file's text. `path` only names the file in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, PerceptionError> {
        let sections = parse_sections(text, path)?;
        let err = |line: usize, reason: String| PerceptionError::DarknetCfg {
            path: path.to_owned(),
            line,
            reason,
        };
        let (net, layers) = sections
            .split_first()
            .ok_or_else(|| err(1, "the file has no sections".to_owned()))?;
        if net.kind != "net" && net.kind != "network" {
            return Err(err(
                net.line,
                format!("the first section is [{}], expected [net]", net.kind),
            ));
        }
        let input_width_px = net.usize_or("width", 416, path)?;
        let input_height_px = net.usize_or("height", 416, path)?;
        let input_channels = net.usize_or("channels", 3, path)?;
        if input_width_px == 0 || input_height_px == 0 || input_channels == 0 {
            return Err(err(
                net.line,
                "[net] width, height and channels must be positive".to_owned(),
            ));
        }

        let mut walk = LayerWalk {
            path,
            input_channels,
            out_channels: Vec::with_capacity(layers.len()),
            convolutions: Vec::new(),
            parameters: 0,
            classes: None,
        };
        for (index, s) in layers.iter().enumerate() {
            let channels = walk.layer(index, s)?;
            walk.out_channels.push(channels);
        }
        Ok(Self {
            input_width_px,
            input_height_px,
            input_channels,
            convolutions: walk.convolutions,
            classes: walk.classes,
        })
    }

    /// Reads and parses a cfg file.
    #[expect(
        clippy::disallowed_methods,
        reason = "the model loaders read the files the user names"
    )]
    pub fn read(path: &Path) -> Result<Self, PerceptionError> {
        let text = std::fs::read_to_string(path).map_err(|source| PerceptionError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// float32 parameters a matching weights file holds after its header; at most
    /// [`MAX_PARAMETERS`] for a parsed cfg.
    pub fn parameter_count(&self) -> u64 {
        self.convolutions
            .iter()
            .map(|c| c.parameter_count() as u64)
            .sum()
    }
}

/// Header length in bytes for a weights file starting with `major`, `minor`.
pub fn header_len(major: i32, minor: i32) -> u64 {
    // In i64: the header's version numbers are untrusted and `major * 10` overflows i32.
    if i64::from(major) * 10 + i64::from(minor) >= 2 && major < 1000 && minor < 1000 {
        20
    } else {
        16
    }
}

/// Checks that `weights_path` holds exactly the parameters `cfg` needs.
#[expect(
    clippy::disallowed_methods,
    reason = "the model loaders read the files the user names"
)]
pub fn validate_weights(
    cfg: &DarknetCfg,
    cfg_path: &Path,
    weights_path: &Path,
) -> Result<(), PerceptionError> {
    let io = |source| PerceptionError::Io {
        path: weights_path.to_owned(),
        source,
    };
    let mut file = std::fs::File::open(weights_path).map_err(io)?;
    let actual_bytes = file.metadata().map_err(io)?.len();
    let parameters = cfg.parameter_count();
    let mut head = [0u8; 8];
    let header_bytes = match file.read_exact(&mut head) {
        Ok(()) => {
            let major = i32::from_le_bytes([head[0], head[1], head[2], head[3]]);
            let minor = i32::from_le_bytes([head[4], head[5], head[6], head[7]]);
            header_len(major, minor)
        }
        // Too short for a header: report against the usual 20-byte one.
        Err(_) => 20,
    };
    // At most 20 + 4 · MAX_PARAMETERS for a parsed cfg; saturating all the same (no file has
    // u64::MAX bytes, so a saturated size still fails the check).
    let expected_bytes = parameters.saturating_mul(4).saturating_add(header_bytes);
    if actual_bytes != expected_bytes {
        return Err(PerceptionError::WeightsSize {
            weights_path: weights_path.to_owned(),
            cfg_path: PathBuf::from(cfg_path),
            expected_bytes,
            actual_bytes,
            header_bytes,
            parameters,
        });
    }
    Ok(())
}

/// One convolutional layer's parameters, in file order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ConvWeights {
    pub biases: Vec<f32>,
    /// `(scales, rolling_mean, rolling_variance)` for batch-normalised layers.
    pub batch_norm: Option<(Vec<f32>, Vec<f32>, Vec<f32>)>,
    /// `[filter][in_channel/groups][row][col]`, row-major.
    pub kernel: Vec<f32>,
}

/// Encodes a weights file (version 0.2.0, 20-byte header, `seen` = 0),
/// checking every array's length against the cfg.
pub fn encode_weights(
    cfg: &DarknetCfg,
    layers: &[ConvWeights],
) -> Result<Vec<u8>, PerceptionError> {
    if layers.len() != cfg.convolutions.len() {
        return Err(PerceptionError::WeightsLayerCount {
            expected: cfg.convolutions.len(),
            given: layers.len(),
        });
    }
    // Sized from the arrays given (already in memory), not from the cfg's counts.
    let floats: usize = layers
        .iter()
        .map(|w| {
            let batch_norm = w
                .batch_norm
                .as_ref()
                .map_or(0, |(s, m, v)| s.len() + m.len() + v.len());
            w.biases.len() + batch_norm + w.kernel.len()
        })
        .sum();
    let mut out = Vec::with_capacity(20 + 4 * floats);
    for v in [0i32, 2, 0] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&0u64.to_le_bytes());
    for (shape, w) in cfg.convolutions.iter().zip(layers) {
        let check = |field: &'static str, expected: usize, actual: usize| {
            if expected == actual {
                Ok(())
            } else {
                Err(PerceptionError::WeightsShape {
                    layer: shape.layer,
                    field,
                    expected,
                    actual,
                })
            }
        };
        check("biases", shape.filters, w.biases.len())?;
        check("kernel", shape.kernel_len(), w.kernel.len())?;
        let mut arrays: Vec<&[f32]> = vec![&w.biases];
        match (&w.batch_norm, shape.batch_normalize) {
            (Some((scales, mean, var)), true) => {
                check("scales", shape.filters, scales.len())?;
                check("rolling_mean", shape.filters, mean.len())?;
                check("rolling_variance", shape.filters, var.len())?;
                arrays.extend([scales.as_slice(), mean.as_slice(), var.as_slice()]);
            }
            (None, false) => {}
            (Some(_), false) => check("batch_norm", 0, 3 * shape.filters)?,
            (None, true) => check("batch_norm", 3 * shape.filters, 0)?,
        }
        arrays.push(&w.kernel);
        for a in arrays {
            for v in a {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::disallowed_methods)] // tests own their files
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn parse_never_panics(text in "(\\[[a-z]{0,14}\\]\n|[a-z_]{1,16} ?= ?-?[0-9, ]{0,8}\n|#.*\n|.{0,20}\n){0,30}") {
            if let Ok(cfg) = DarknetCfg::parse(&text, Path::new("fuzz.cfg")) {
                // Whatever parses has consistent shapes.
                for c in &cfg.convolutions {
                    prop_assert!(c.filters > 0 && c.size > 0 && c.in_channels % c.groups == 0);
                }
            }
        }

        #[test]
        fn arbitrary_text_never_panics(text in ".{0,400}") {
            let _ = DarknetCfg::parse(&text, Path::new("fuzz.cfg"));
        }
    }

    const TINY: &str = "[net]\nwidth=64\nheight=32\nchannels=3\n\n[convolutional]\nbatch_normalize=1\nfilters=4\nsize=3\nstride=1\npad=1\nactivation=leaky\n\n[maxpool]\nsize=2\nstride=2\n\n[convolutional]\nfilters=12 # (5+1)*2\nsize=1\nactivation=linear\n\n[yolo]\nmask=0,1\nanchors=8,8, 16,16\nclasses=1\nnum=2\n\n[route]\nlayers=-2, 0\n\n[convolutional]\nfilters=2\nsize=1\ngroups=2\n";

    #[test]
    fn shapes_follow_routes_and_groups() {
        let cfg = DarknetCfg::parse(TINY, Path::new("tiny.cfg")).unwrap();
        assert_eq!(
            (cfg.input_width_px, cfg.input_height_px, cfg.input_channels),
            (64, 32, 3)
        );
        assert_eq!(cfg.classes, Some(1));
        let counts: Vec<usize> = cfg
            .convolutions
            .iter()
            .map(ConvShape::parameter_count)
            .collect();
        // 4·4 + 4·3·9; 12 + 12·4; route = 12 + 4 = 16 channels, groups 2: 2 + 2·8.
        assert_eq!(counts, vec![16 + 108, 12 + 48, 2 + 16]);
        assert_eq!(cfg.convolutions[2].in_channels, 16);
        assert_eq!(cfg.parameter_count(), 124 + 60 + 18);
    }

    #[test]
    fn bad_cfgs_name_the_line() {
        let cases = [
            ("", 1),
            ("[convolutional]\nfilters=3\n", 1),
            ("[net]\nwidth=abc\n", 2),
            ("[net]\n[convolutional]\nfilters=0\n", 2),
            ("[net]\n[route]\nlayers=-1\n", 3),
            ("[net]\n[lstm]\n", 2),
            ("width=3\n[net]\n", 1),
            ("[net\n", 1),
        ];
        for (text, line) in cases {
            match DarknetCfg::parse(text, Path::new("x.cfg")) {
                Err(PerceptionError::DarknetCfg { line: l, .. }) => assert_eq!(l, line, "{text:?}"),
                other => panic!("{text:?}: {other:?}"),
            }
        }
    }

    #[test]
    fn encoder_checks_shapes_and_writes_the_exact_size() {
        let cfg = DarknetCfg::parse(TINY, Path::new("tiny.cfg")).unwrap();
        let layers: Vec<ConvWeights> = cfg
            .convolutions
            .iter()
            .map(|c| ConvWeights {
                biases: vec![0.5; c.filters],
                batch_norm: c.batch_normalize.then(|| {
                    (
                        vec![1.0; c.filters],
                        vec![0.0; c.filters],
                        vec![1.0; c.filters],
                    )
                }),
                kernel: vec![0.25; c.kernel_len()],
            })
            .collect();
        let bytes = encode_weights(&cfg, &layers).unwrap();
        assert_eq!(bytes.len() as u64, 20 + 4 * cfg.parameter_count());
        // First float after the header is layer 0's first bias.
        assert_eq!(f32::from_le_bytes(bytes[20..24].try_into().unwrap()), 0.5);

        let mut short = layers.clone();
        short[1].kernel.pop();
        assert!(matches!(
            encode_weights(&cfg, &short),
            Err(PerceptionError::WeightsShape {
                layer: 2,
                field: "kernel",
                ..
            })
        ));
        assert!(matches!(
            encode_weights(&cfg, &layers[..2]),
            Err(PerceptionError::WeightsLayerCount {
                expected: 3,
                given: 2
            })
        ));
    }

    #[test]
    fn header_length_follows_the_version() {
        assert_eq!(header_len(0, 2), 20);
        assert_eq!(header_len(0, 1), 16);
        assert_eq!(header_len(1, 0), 20);
        assert_eq!(header_len(1000, 0), 16);
    }

    #[test]
    fn extreme_header_versions_do_not_overflow() {
        // `major * 10` overflowed i32 for these.
        assert_eq!(header_len(i32::MAX, 0), 16);
        assert_eq!(header_len(i32::MIN, 2), 16);
        assert_eq!(header_len(0, i32::MAX), 16);

        // The same through a weights file's bytes: major = i32::MAX gives the 16-byte header.
        let cfg = DarknetCfg::parse(TINY, Path::new("tiny.cfg")).unwrap();
        let mut bytes = Vec::new();
        for v in [i32::MAX, 0, 0, 0] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.resize(16 + 4 * cfg.parameter_count() as usize, 0);
        let path = std::env::temp_dir().join(format!(
            "skyframe-darknet-header-{}.weights",
            std::process::id()
        ));
        std::fs::write(&path, &bytes).unwrap();
        let result = validate_weights(&cfg, Path::new("tiny.cfg"), &path);
        std::fs::remove_file(&path).unwrap();
        result.unwrap();
    }

    #[test]
    fn oversized_cfgs_are_errors_not_overflows() {
        let cases = [
            // filters · in_channels · size² overflows usize.
            (
                format!("[net]\n[convolutional]\nfilters={}\nsize=3\n", usize::MAX),
                2,
            ),
            // Each layer fits; together they exceed MAX_PARAMETERS (2 · (46341² + 1) > 2³²).
            (
                "[net]\nchannels=1\n[convolutional]\nfilters=1\nsize=46341\n[convolutional]\nfilters=1\nsize=46341\n"
                    .to_owned(),
                6,
            ),
            // [reorg]: channels · stride² overflows usize.
            (format!("[net]\n[reorg]\nstride={}\n", 1u64 << 32), 2),
            // [route]: 3 · 2⁶² channels twice overflows usize.
            (
                format!("[net]\n[reorg]\nstride={}\n[route]\nlayers=0,0\n", 1u64 << 31),
                5,
            ),
        ];
        for (text, line) in cases {
            match DarknetCfg::parse(&text, Path::new("x.cfg")) {
                Err(PerceptionError::DarknetCfg { line: l, .. }) => {
                    assert_eq!(l, line, "{text:?}")
                }
                other => panic!("{text:?}: {other:?}"),
            }
        }
    }
}
