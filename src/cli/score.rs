//! `skyframe score`: scores a set of detection boxes against a reference
//! composition and prints D^c and the fitted subject mixture. The JSON input
//! and output are documented in docs/composition.md; this module only parses,
//! calls `skyframe_composition::score_frame` and prints.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use serde::{Deserialize, Serialize};
use skyframe_composition::{
    FrameScore, Gaussian2, Gmm2, ImageSize, KlMethod, PixelBox, Reference, ScoreConfig, score_frame,
};

#[derive(Debug, clap::Args)]
pub struct ScoreArgs {
    /// JSON file: {"image":[W,H], "boxes":[[u0,v0,u1,v1],...]}, optionally "reference" and "expected_subjects".
    #[arg(
        long,
        value_name = "FILE.json",
        required_unless_present = "input",
        conflicts_with_all = ["input", "yolo_cfg", "yolo_weights", "yolo_size", "cascade", "out", "every"]
    )]
    boxes: Option<PathBuf>,
    /// A photo (.png, .jpg, …) or a video to detect the people in and score instead of --boxes.
    #[arg(value_name = "IMAGE|VIDEO")]
    input: Option<PathBuf>,
    #[command(flatten)]
    media: super::score_media::MediaArgs,
    /// A reference preset name or a reference TOML file (overridden by the input's "reference").
    #[arg(long, value_name = "NAME|FILE", default_value = "rule-of-thirds-2")]
    reference: String,
    /// KL method: closed-form, variational, matching, unscented, product, durrieu-lower,
    /// durrieu-upper, monte-carlo[:SAMPLES[:SEED]], image-quadrature[:WxH][:CELLS].
    #[arg(long, value_name = "METHOD", default_value = "variational")]
    kl: String,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

/// The input file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BoxesFile {
    image: [f64; 2],
    boxes: Vec<[f64; 4]>,
    #[serde(default)]
    reference: Option<Vec<JsonComponent>>,
    #[serde(default)]
    expected_subjects: Option<usize>,
}

/// A mixture component in pixels, as read and as printed.
#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct JsonComponent {
    weight: f64,
    mean: [f64; 2],
    cov: [[f64; 2]; 2],
}

#[derive(Debug, Serialize)]
struct Output<'a> {
    dc: f64,
    kl: f64,
    kl_method: &'static str,
    edge_penalty: f64,
    lost_subjects: f64,
    used_vb: bool,
    subjects_seen: usize,
    phantom_subjects: usize,
    reference_name: &'a str,
    reference: Vec<JsonComponent>,
    mixture: Vec<JsonComponent>,
}

pub fn run(args: ScoreArgs) -> anyhow::Result<()> {
    let Some(path) = &args.boxes else {
        // clap requires one of --boxes and IMAGE|VIDEO.
        let input = args
            .input
            .as_deref()
            .context("give --boxes FILE.json or an IMAGE|VIDEO")?;
        let reference = load_reference(&args.reference)?;
        let scoring = super::score_media::Scoring {
            reference: &reference,
            kl: &args.kl,
            json: args.json,
        };
        return super::score_media::run(input, &args.media, &scoring);
    };
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading boxes file {}", path.display()))?;
    let input: BoxesFile = serde_json::from_str(&text)
        .with_context(|| format!("parsing boxes file {}", path.display()))?;
    let image = ImageSize {
        width_px: input.image[0],
        height_px: input.image[1],
    };
    image
        .validate()
        .with_context(|| format!("in {}", path.display()))?;
    let boxes: Vec<PixelBox> = input.boxes.iter().map(|b| PixelBox::from(*b)).collect();
    let reference = match &input.reference {
        Some(components) => {
            let mixture =
                Gmm2::new_named(components.iter().map(to_gaussian).collect(), "reference")
                    .with_context(|| format!("in {}", path.display()))?;
            Reference::from_pixels("input reference", &mixture, image)
                .with_context(|| format!("reference of {}", path.display()))?
        }
        None => load_reference(&args.reference)?,
    };
    let kl = KlMethod::parse_with_image(&args.kl, Some(image)).context("--kl")?;
    let config = ScoreConfig {
        kl,
        expected_subjects: input.expected_subjects,
        ..ScoreConfig::default()
    };
    let score = score_frame(&boxes, image, &reference, &config)
        .with_context(|| format!("scoring {}", path.display()))?;
    let q = reference
        .to_pixels(image)
        .with_context(|| format!("reference `{}`", reference.name()))?;
    let output = Output {
        dc: score.dc,
        kl: score.kl,
        kl_method: kl.name(),
        edge_penalty: score.edge_penalty,
        lost_subjects: score.lost_subjects,
        used_vb: score.used_vb,
        subjects_seen: score.subjects_seen,
        phantom_subjects: score.phantom_subjects,
        reference_name: reference.name(),
        reference: to_json(&q),
        mixture: to_json(&score.mixture),
    };
    let text = if args.json {
        let mut line = serde_json::to_string(&output).context("encoding JSON")?;
        line.push('\n');
        line
    } else {
        render_text(&score, &kl, &reference, &q)
    };
    // Written in one go so that a closed pipe is an error, not a panic.
    std::io::stdout()
        .lock()
        .write_all(text.as_bytes())
        .context("writing to stdout")
}

/// `--reference`: a preset by name (or alias), else a TOML file by path.
pub(super) fn load_reference(spec: &str) -> anyhow::Result<Reference> {
    skyframe_runtime::config::load_reference(spec)
        .map_err(|error| anyhow::anyhow!("--reference `{spec}`: {error}"))
}

fn to_gaussian(c: &JsonComponent) -> Gaussian2 {
    Gaussian2 {
        weight: c.weight,
        mean_px: c.mean,
        cov_px2: c.cov,
    }
}

fn to_json(mixture: &Gmm2) -> Vec<JsonComponent> {
    mixture
        .components()
        .iter()
        .map(|g| JsonComponent {
            weight: g.weight,
            mean: g.mean_px,
            cov: g.cov_px2,
        })
        .collect()
}

fn render_text(score: &FrameScore, kl: &KlMethod, reference: &Reference, q: &Gmm2) -> String {
    // Writing into a String cannot fail.
    let mut out = String::new();
    let _ = writeln!(
        out,
        "D^c = {:.4}  (KL {:.4} by {} + lost-subject penalty {:.4})",
        score.dc,
        score.kl,
        kl.name(),
        score.edge_penalty
    );
    let description = match reference.description() {
        "" => String::new(),
        d => format!(" — {d}"),
    };
    let _ = writeln!(out, "reference: {}{description}", reference.name());
    let _ = writeln!(
        out,
        "subjects: {} seen, {:.2} lost, VB clustering: {}",
        score.subjects_seen,
        score.lost_subjects,
        if score.used_vb { "yes" } else { "no" }
    );
    render_mixture(
        &mut out,
        "fitted subject mixture",
        &score.mixture,
        score.phantom_subjects,
    );
    render_mixture(&mut out, "reference mixture", q, 0);
    out
}

fn render_mixture(out: &mut String, title: &str, mixture: &Gmm2, phantoms: usize) {
    let _ = writeln!(out, "{title} ({} components, pixels):", mixture.len());
    let first_phantom = mixture.len().saturating_sub(phantoms);
    for (i, g) in mixture.components().iter().enumerate() {
        let [[a, b], [_, c]] = g.cov_px2;
        let note = if i >= first_phantom {
            "  (phantom of a lost subject)"
        } else {
            ""
        };
        let _ = writeln!(
            out,
            "  weight {:.3}  mean ({:.1}, {:.1})  cov [[{a:.1}, {b:.1}], [{b:.1}, {c:.1}]]{note}",
            g.weight, g.mean_px[0], g.mean_px[1]
        );
    }
}
