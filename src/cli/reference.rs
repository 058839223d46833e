//! `skyframe reference --from-photo IMAGE [--name NAME] --out FILE.toml
//! [--preview OUT.png] [detector options]`: "make it look like this photo".
//! Detects the people in a photo the user likes, fits their mixture as
//! `score` does (`skyframe_composition::reference_from_boxes`) and writes it
//! as a reference TOML file (docs/composition.md), usable at once by `sim`,
//! `run` (`[mission] reference`), `plan` and `score`. A photo without a
//! detected person is an error and nothing is written. This module only wires
//! perception and composition.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use skyframe_composition::{
    CompositionError, ImageSize, PixelBox, Reference, ScoreConfig, reference_from_boxes,
    score_frame,
};
use skyframe_perception::{Bgr, Frame};

use super::score_media::DetectorArgs;

#[derive(Debug, clap::Args)]
pub struct ReferenceArgs {
    /// The photo whose composition to fly for (any format OpenCV reads).
    #[arg(long, value_name = "IMAGE")]
    from_photo: PathBuf,
    /// The reference's name (default: the photo's file name without extension).
    #[arg(long, value_name = "NAME")]
    name: Option<String>,
    /// Write the reference TOML here.
    #[arg(long, value_name = "FILE.toml")]
    out: PathBuf,
    /// Also draw the people and the reference's 2σ ellipses on the photo, here (.png, .jpg).
    #[arg(long, value_name = "OUT.png")]
    preview: Option<PathBuf>,
    #[command(flatten)]
    detector: DetectorArgs,
}

pub fn run(args: ReferenceArgs) -> anyhow::Result<()> {
    let photo = &args.from_photo;
    let mut frame =
        Frame::read_image(photo).with_context(|| format!("reading photo {}", photo.display()))?;
    let mut detector = args.detector.build()?;
    let people = detector
        .detect(&frame)
        .with_context(|| format!("detecting people in {}", photo.display()))?;
    let image = ImageSize {
        width_px: f64::from(frame.width_px()),
        height_px: f64::from(frame.height_px()),
    };
    let boxes: Vec<PixelBox> = people
        .iter()
        .map(|d| PixelBox {
            u0_px: d.u0_px,
            v0_px: d.v0_px,
            u1_px: d.u1_px,
            v1_px: d.v1_px,
        })
        .collect();
    let name = match &args.name {
        Some(name) => name.clone(),
        None => default_name(photo),
    };
    let config = ScoreConfig::default();
    let reference = match reference_from_boxes(&name, &boxes, image, &config) {
        Ok(r) => r,
        Err(CompositionError::NoSubjects) => bail!(
            "no person detected in {} by the {} detector: a reference needs at least one \
             (try another --detector, or a photo where the people are larger)",
            photo.display(),
            detector.name()
        ),
        Err(e) => return Err(e).context("fitting the people's mixture"),
    };
    let reference = Reference::new(
        reference.name().to_owned(),
        format!(
            "from the photo {}: {} {} found by the {} detector",
            photo.file_name().map_or_else(
                || photo.display().to_string(),
                |f| f.to_string_lossy().into_owned()
            ),
            people.len(),
            if people.len() == 1 {
                "person"
            } else {
                "people"
            },
            detector.name()
        ),
        reference.components().to_vec(),
    )
    .context("the reference")?;
    // The photo against its own reference: 0 up to the share of a person the
    // frame's edge cuts off (the lost-subject penalty).
    let own = score_frame(&boxes, image, &reference, &config)
        .context("scoring the photo against its reference")?;
    let text = reference
        .to_toml_string()
        .context("encoding the reference")?;
    std::fs::write(&args.out, text)
        .with_context(|| format!("writing the reference {}", args.out.display()))?;
    if let Some(preview) = &args.preview {
        draw_preview(&mut frame, &reference, &people, image)?;
        frame
            .write_image(preview)
            .with_context(|| format!("writing the preview {}", preview.display()))?;
    }
    println!(
        "reference `{}` ({} {}, {}×{} px) written to {}; the photo scores D^c = {:.4} against it{}",
        reference.name(),
        reference.components().len(),
        if reference.components().len() == 1 {
            "component"
        } else {
            "components"
        },
        image.width_px,
        image.height_px,
        args.out.display(),
        own.dc,
        if own.edge_penalty > 0.0 {
            format!(
                " (of which {:.4} because the frame's edge cuts {:.2} of a person off)",
                own.edge_penalty, own.lost_subjects
            )
        } else {
            String::new()
        }
    );
    Ok(())
}

/// The photo's file stem, or `from-photo` when it has none.
fn default_name(photo: &Path) -> String {
    photo
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "from-photo".into())
}

fn draw_preview(
    frame: &mut Frame,
    reference: &Reference,
    people: &[skyframe_perception::Detection],
    image: ImageSize,
) -> anyhow::Result<()> {
    let magenta = Bgr(220, 60, 220);
    for d in people {
        frame.draw_box(d, Bgr(60, 220, 60), Some(&format!("{:.2}", d.confidence)))?;
    }
    for g in reference.to_pixels(image)?.components() {
        frame.draw_gaussian(g.mean_px, g.cov_px2, 2.0, magenta)?;
    }
    frame.draw_text(
        &format!(
            "reference {} (magenta, 2-sigma), people (green)",
            reference.name()
        ),
        8.0,
        24.0,
        Bgr(255, 255, 255),
        0.5,
    )?;
    Ok(())
}
