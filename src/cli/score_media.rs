//! `skyframe score IMAGE|VIDEO`: detects the people in a photo or in every
//! frame of a video with a `skyframe_perception` detector, scores each frame
//! with `skyframe_composition::score_frame` and prints D^c (for a video, one
//! line a frame and the best frame). `--out` writes the annotated image or
//! video. Formats are documented in docs/perception.md; this module only
//! wires the two crates.

use std::fmt::Write as _;
use std::io::Write as _;
use std::num::NonZeroU32;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use serde::Serialize;
use skyframe_composition::{
    FrameScore, Gmm2, ImageSize, KlMethod, PixelBox, Reference, ScoreConfig, score_frame,
};
use skyframe_perception::{
    Bgr, CascadeConfig, Detection, Detector, DetectorConfig, Frame, HogConfig, IouTracker,
    TrackerConfig, VideoReader, VideoWriter, YoloConfig,
};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DetectorKind {
    /// OpenCV's built-in HOG people detector (needs no files).
    Hog,
    /// YOLOv3 Darknet: needs --yolo-cfg and --yolo-weights.
    Yolo,
    /// A Haar/LBP cascade (default: opencv-data's full-body cascade).
    Cascade,
}

/// Which person detector runs on pixels, and its files (shared by `score`
/// and `reference --from-photo`).
#[derive(Debug, clap::Args)]
pub struct DetectorArgs {
    /// Person detector.
    #[arg(long, value_enum, default_value_t = DetectorKind::Hog)]
    pub detector: DetectorKind,
    /// Darknet cfg file (--detector yolo).
    #[arg(long, value_name = "FILE.cfg", required_if_eq("detector", "yolo"))]
    pub yolo_cfg: Option<PathBuf>,
    /// Darknet weights file (--detector yolo); its size is checked against the cfg.
    #[arg(long, value_name = "FILE.weights", required_if_eq("detector", "yolo"))]
    pub yolo_weights: Option<PathBuf>,
    /// Network input width in pixels, a multiple of 32; the height follows
    /// the frame's aspect (default: the cfg's larger side as the long side).
    #[arg(long, value_name = "PX")]
    pub yolo_size: Option<u32>,
    /// Smallest person probability kept (--detector yolo).
    #[arg(long, value_name = "P", default_value_t = 0.5)]
    pub yolo_confidence: f32,
    /// Cascade XML file (--detector cascade; default: opencv-data's full-body cascade).
    #[arg(long, value_name = "FILE.xml")]
    pub cascade: Option<PathBuf>,
}

impl DetectorArgs {
    /// The detector these options name, ready to run.
    pub fn build(&self) -> anyhow::Result<Box<dyn Detector>> {
        let config = match self.detector {
            DetectorKind::Hog => DetectorConfig::Hog(HogConfig::default()),
            DetectorKind::Yolo => {
                let (Some(cfg), Some(weights)) = (&self.yolo_cfg, &self.yolo_weights) else {
                    bail!("--detector yolo needs --yolo-cfg and --yolo-weights");
                };
                let mut c = YoloConfig::new(cfg, weights);
                c.input_width_px = self.yolo_size;
                c.confidence_threshold = self.yolo_confidence;
                DetectorConfig::Yolo(c)
            }
            DetectorKind::Cascade => DetectorConfig::Cascade(match &self.cascade {
                Some(path) => CascadeConfig::with_path(path),
                None => CascadeConfig::default(),
            }),
        };
        config
            .build()
            .with_context(|| format!("setting up the {:?} detector", self.detector))
    }
}

/// Options of the IMAGE|VIDEO form; `score` makes them conflict with `--boxes`.
#[derive(Debug, clap::Args)]
pub struct MediaArgs {
    #[command(flatten)]
    pub detector: DetectorArgs,
    /// Write the annotated image (.png, .jpg) or video (.avi, .mp4) here.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Score only every Nth frame of a video.
    #[arg(long, value_name = "N", default_value = "1")]
    pub every: NonZeroU32,
}

/// The scoring settings shared with the `--boxes` form.
pub struct Scoring<'a> {
    pub reference: &'a Reference,
    /// `--kl`, parsed per input because `image-quadrature` takes the image size.
    pub kl: &'a str,
    pub json: bool,
}

const IMAGE_EXTENSIONS: &[&str] = &[
    "png", "jpg", "jpeg", "jpe", "bmp", "tif", "tiff", "webp", "pbm", "pgm", "ppm", "pnm",
];

fn is_image(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

pub fn run(input: &Path, args: &MediaArgs, scoring: &Scoring<'_>) -> anyhow::Result<()> {
    let mut detector = args.detector.build()?;
    let text = if is_image(input) {
        score_image(input, args, scoring, detector.as_mut())?
    } else {
        score_video(input, args, scoring, detector.as_mut())?
    };
    // Written in one go so that a closed pipe is an error, not a panic.
    std::io::stdout()
        .lock()
        .write_all(text.as_bytes())
        .context("writing to stdout")
}

/// One frame's detections and score.
struct Scored {
    size: ImageSize,
    people: Vec<(Option<u64>, Detection)>,
    score: FrameScore,
    kl_name: &'static str,
    reference_px: Gmm2,
}

fn score_people(
    frame: &Frame,
    people: Vec<(Option<u64>, Detection)>,
    scoring: &Scoring<'_>,
) -> anyhow::Result<Scored> {
    let size = ImageSize {
        width_px: f64::from(frame.width_px()),
        height_px: f64::from(frame.height_px()),
    };
    let kl = KlMethod::parse_with_image(scoring.kl, Some(size)).context("--kl")?;
    let config = ScoreConfig {
        kl,
        ..ScoreConfig::default()
    };
    let boxes: Vec<PixelBox> = people
        .iter()
        .map(|(_, d)| PixelBox {
            u0_px: d.u0_px,
            v0_px: d.v0_px,
            u1_px: d.u1_px,
            v1_px: d.v1_px,
        })
        .collect();
    let score = score_frame(&boxes, size, scoring.reference, &config)
        .context("scoring the detected people")?;
    let reference_px = scoring
        .reference
        .to_pixels(size)
        .with_context(|| format!("reference `{}`", scoring.reference.name()))?;
    Ok(Scored {
        size,
        people,
        score,
        kl_name: kl.name(),
        reference_px,
    })
}

fn annotate(frame: &mut Frame, scored: &Scored, reference_name: &str) -> anyhow::Result<()> {
    let green = Bgr(60, 220, 60);
    let yellow = Bgr(0, 220, 255);
    let magenta = Bgr(220, 60, 220);
    for g in scored.reference_px.components() {
        frame.draw_gaussian(g.mean_px, g.cov_px2, 2.0, magenta)?;
    }
    for g in scored.score.mixture.components() {
        frame.draw_gaussian(g.mean_px, g.cov_px2, 2.0, yellow)?;
    }
    for (id, d) in &scored.people {
        let label = match id {
            Some(id) => format!("#{id} {:.2}", d.confidence),
            None => format!("{:.2}", d.confidence),
        };
        frame.draw_box(d, green, Some(&label))?;
    }
    let headline = if scored.people.is_empty() {
        "no person detected".to_owned()
    } else {
        format!("D^c = {:.4}", scored.score.dc)
    };
    frame.draw_text(&headline, 8.0, 24.0, Bgr(255, 255, 255), 0.7)?;
    frame.draw_text(
        &format!("reference {reference_name} (magenta), subjects (yellow), 2-sigma"),
        8.0,
        44.0,
        Bgr(255, 255, 255),
        0.45,
    )?;
    Ok(())
}

#[derive(Serialize)]
struct JsonPerson {
    #[serde(skip_serializing_if = "Option::is_none")]
    id: Option<u64>,
    #[serde(rename = "box")]
    bbox: [f64; 4],
    confidence: f64,
}

#[derive(Serialize)]
struct JsonComponent {
    weight: f64,
    mean: [f64; 2],
    cov: [[f64; 2]; 2],
}

#[derive(Serialize)]
struct JsonScore {
    people: Vec<JsonPerson>,
    dc: f64,
    kl: f64,
    kl_method: &'static str,
    edge_penalty: f64,
    used_vb: bool,
    subjects_seen: usize,
    mixture: Vec<JsonComponent>,
}

impl JsonScore {
    fn new(s: &Scored) -> Self {
        Self {
            people: s
                .people
                .iter()
                .map(|(id, d)| JsonPerson {
                    id: *id,
                    bbox: [d.u0_px, d.v0_px, d.u1_px, d.v1_px],
                    confidence: d.confidence,
                })
                .collect(),
            dc: s.score.dc,
            kl: s.score.kl,
            kl_method: s.kl_name,
            edge_penalty: s.score.edge_penalty,
            used_vb: s.score.used_vb,
            subjects_seen: s.score.subjects_seen,
            mixture: s
                .score
                .mixture
                .components()
                .iter()
                .map(|g| JsonComponent {
                    weight: g.weight,
                    mean: g.mean_px,
                    cov: g.cov_px2,
                })
                .collect(),
        }
    }
}

#[derive(Serialize)]
struct JsonImage<'a> {
    input: &'a Path,
    detector: &'static str,
    width_px: f64,
    height_px: f64,
    reference_name: &'a str,
    #[serde(flatten)]
    score: JsonScore,
}

fn score_image(
    input: &Path,
    args: &MediaArgs,
    scoring: &Scoring<'_>,
    detector: &mut dyn Detector,
) -> anyhow::Result<String> {
    let mut frame =
        Frame::read_image(input).with_context(|| format!("reading image {}", input.display()))?;
    let people = detector
        .detect(&frame)
        .with_context(|| format!("detecting people in {}", input.display()))?;
    let scored = score_people(
        &frame,
        people.into_iter().map(|d| (None, d)).collect(),
        scoring,
    )
    .with_context(|| format!("in {}", input.display()))?;
    if let Some(out) = &args.out {
        annotate(&mut frame, &scored, scoring.reference.name())?;
        frame
            .write_image(out)
            .with_context(|| format!("writing annotated image {}", out.display()))?;
    }
    let name = scoring.reference.name();
    if scoring.json {
        let json = JsonImage {
            input,
            detector: detector.name(),
            width_px: scored.size.width_px,
            height_px: scored.size.height_px,
            reference_name: name,
            score: JsonScore::new(&scored),
        };
        return Ok(serde_json::to_string(&json).context("encoding JSON")? + "\n");
    }
    // Writing into a String cannot fail.
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{} ({}×{} px): {} {} by {}",
        input.display(),
        scored.size.width_px,
        scored.size.height_px,
        scored.people.len(),
        if scored.people.len() == 1 {
            "person"
        } else {
            "people"
        },
        detector.name()
    );
    for (i, (_, d)) in scored.people.iter().enumerate() {
        let _ = writeln!(
            out,
            "  person {}: box ({:.0}, {:.0})–({:.0}, {:.0}) px, confidence {:.3}",
            i + 1,
            d.u0_px,
            d.v0_px,
            d.u1_px,
            d.v1_px,
            d.confidence
        );
    }
    let _ = writeln!(
        out,
        "D^c = {:.4}  (KL {:.4} by {} + lost-subject penalty {:.4}; reference {name}{})",
        scored.score.dc,
        scored.score.kl,
        scored.kl_name,
        scored.score.edge_penalty,
        if scored.score.used_vb {
            "; VB clustering"
        } else {
            ""
        }
    );
    Ok(out)
}

#[derive(Serialize)]
struct JsonFrame {
    index: u64,
    t_s: f64,
    #[serde(flatten)]
    score: JsonScore,
}

#[derive(Serialize)]
struct JsonVideo<'a> {
    input: &'a Path,
    detector: &'static str,
    reference_name: &'a str,
    frames: Vec<JsonFrame>,
    /// Index of the frame with the lowest D^c among frames with people.
    best_frame: Option<u64>,
    best_dc: Option<f64>,
}

fn score_video(
    input: &Path,
    args: &MediaArgs,
    scoring: &Scoring<'_>,
    detector: &mut dyn Detector,
) -> anyhow::Result<String> {
    let mut reader =
        VideoReader::open(input).with_context(|| format!("reading video {}", input.display()))?;
    let fps = reader.fps();
    let every = u64::from(args.every.get());
    // Ids stay with people across the scored frames.
    let mut tracker = IouTracker::new(TrackerConfig::default()).context("tracker settings")?;
    let mut writer: Option<VideoWriter> = None;
    let mut text = String::new();
    let mut frames = Vec::new();
    let mut best: Option<(u64, f64)> = None;
    let mut index: u64 = 0;
    while let Some(mut frame) = reader
        .next_frame()
        .with_context(|| format!("reading frame {index} of {}", input.display()))?
    {
        let this = index;
        index += 1;
        if !this.is_multiple_of(every) {
            continue;
        }
        let people = detector
            .detect(&frame)
            .with_context(|| format!("detecting people in frame {this}"))?;
        let tracked = tracker.update(&people);
        let scored = score_people(
            &frame,
            tracked.iter().map(|t| (Some(t.id), t.detection)).collect(),
            scoring,
        )
        .with_context(|| format!("frame {this} of {}", input.display()))?;
        let t_s = if fps > 0.0 { this as f64 / fps } else { 0.0 };
        let has_people = !scored.people.is_empty();
        if has_people && best.is_none_or(|(_, dc)| scored.score.dc < dc) {
            best = Some((this, scored.score.dc));
        }
        if let Some(out) = &args.out {
            annotate(&mut frame, &scored, scoring.reference.name())?;
            if writer.is_none() {
                let out_fps = if fps > 0.0 { fps / every as f64 } else { 10.0 };
                writer = Some(
                    VideoWriter::create(out, out_fps, frame.width_px(), frame.height_px())
                        .with_context(|| format!("creating annotated video {}", out.display()))?,
                );
            }
            if let Some(w) = writer.as_mut() {
                w.write(&frame)
                    .with_context(|| format!("writing frame {this} to {}", out.display()))?;
            }
        }
        if scoring.json {
            frames.push(JsonFrame {
                index: this,
                t_s,
                score: JsonScore::new(&scored),
            });
        } else {
            let dc = if has_people {
                format!("{:.4}", scored.score.dc)
            } else {
                "-".to_owned()
            };
            let _ = writeln!(
                text,
                "frame {this:5}  t {t_s:8.3} s  people {:2}  D^c {dc}",
                scored.people.len()
            );
        }
    }
    if let (Some(w), Some(out)) = (writer, &args.out) {
        w.finish()
            .with_context(|| format!("closing annotated video {}", out.display()))?;
    }
    if scoring.json {
        let json = JsonVideo {
            input,
            detector: detector.name(),
            reference_name: scoring.reference.name(),
            frames,
            best_frame: best.map(|b| b.0),
            best_dc: best.map(|b| b.1),
        };
        return Ok(serde_json::to_string(&json).context("encoding JSON")? + "\n");
    }
    match best {
        Some((i, dc)) => {
            let t = if fps > 0.0 {
                format!(" (t {:.3} s)", i as f64 / fps)
            } else {
                String::new()
            };
            let _ = writeln!(text, "best frame: {i}{t}, D^c = {dc:.4}");
        }
        None => {
            let _ = writeln!(
                text,
                "best frame: none (no person detected in any scored frame)"
            );
        }
    }
    Ok(text)
}
