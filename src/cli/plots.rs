//! `skyframe sim`'s pictures of a mission: `map.png`, `trajectory.png`,
//! `photo.png` and `photo-plain.png` (in the binary, so that plotters is not
//! linked into the daemon's crates).
//!
//! Contract: each function draws into an RGB buffer with plotters' bitmap
//! backend and writes one PNG (png crate). Labels use the DejaVu Sans font
//! loaded once at run time from [`FONT_PATH`] (Debian's `fonts-dejavu-core`,
//! installed by `scripts/setup.sh`); a missing font is a clear error, not a
//! panic. The only I/O is the font read and the PNG write.
//! - map: left, the planner's composition map marginalised over z (mean of
//!   M over z, higher is better; "no model" for the baselines); right, the
//!   scene's true noise-free D^c, minimised over z (lower is better); both
//!   with the observations (white dots), the recommendation (red cross) and
//!   the true optimum (green cross).
//! - trajectory: plan (x, y) with the people and the box, and elevation (x, z),
//!   of the true flight path, with observations and the final viewpoint.
//! - photo: the final frame with the detection boxes (green), the subject
//!   mixture's 2σ ellipses (yellow) and the reference's 2σ ellipses (magenta).

use std::path::Path;

use anyhow::Context;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use skyframe_composition::Gmm2;
use skyframe_msgs::Detections;
use skyframe_msgs::link::CameraFrame;
use skyframe_viewpoint::{CompositionMap, ObservationRecord};

use skyframe_sim::Scene;
use skyframe_sim::mission::PathPoint;
use skyframe_sim::truth::TruthGrid;

/// Where the label font is read from.
pub const FONT_PATH: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

static FONT: OnceLock<Result<(), String>> = OnceLock::new();

/// Registers the label font with plotters (once per process).
fn ensure_font() -> anyhow::Result<()> {
    let result = FONT.get_or_init(|| {
        let bytes = std::fs::read(FONT_PATH).map_err(|e| e.to_string())?;
        // plotters keeps fonts for the life of the process; this leaks one font, once.
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| "not a usable TrueType font".to_owned())
    });
    result.clone().map_err(|reason| {
        anyhow::anyhow!(
            "font {FONT_PATH}: {reason} (install Debian's fonts-dejavu-core, e.g. with scripts/setup.sh)"
        )
    })
}

fn draw_err(file: &Path) -> impl Fn(String) -> anyhow::Error + '_ {
    move |reason| anyhow::anyhow!("drawing {}: {reason}", file.display())
}

fn write_png(path: &Path, rgb: &[u8], width: u32, height: u32) -> anyhow::Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("writing {}", path.display()))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let png_err = |source: png::EncodingError| {
        anyhow::Error::new(source).context(format!("encoding {}", path.display()))
    };
    let mut writer = encoder.write_header().map_err(png_err)?;
    writer.write_image_data(rgb).map_err(png_err)?;
    writer.finish().map_err(png_err)
}

/// Draws with `draw` on a white `width`×`height` canvas and writes it to `path`.
fn render_png(
    path: &Path,
    (width, height): (u32, u32),
    background: Option<Vec<u8>>,
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, Shift>) -> Result<(), String>,
) -> anyhow::Result<()> {
    ensure_font()?;
    let mut rgb = background.unwrap_or_else(|| vec![255; width as usize * height as usize * 3]);
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
        draw(&root).map_err(draw_err(path))?;
        root.present().map_err(|e| draw_err(path)(e.to_string()))?;
    }
    write_png(path, &rgb, width, height)
}

fn s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// One heat-map panel over the box's (x, y) with markers.
#[allow(clippy::too_many_arguments)]
fn heat_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    title: &str,
    x_range: (f64, f64),
    y_range: (f64, f64),
    dims: [usize; 2],
    values: Option<&[f64]>,
    higher_is_better: bool,
    observations: &[ObservationRecord],
    recommended_m: Option<[f64; 3]>,
    true_best_m: [f64; 3],
) -> Result<(), String> {
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(46)
        .build_cartesian_2d(x_range.0..x_range.1, y_range.0..y_range.1)
        .map_err(s)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .draw()
        .map_err(s)?;
    let [nx, ny] = dims;
    if let Some(values) = values {
        let finite = values.iter().copied().filter(|v| v.is_finite());
        let (lo, hi) = finite.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
        let span = if hi > lo { hi - lo } else { 1.0 };
        // Cells centred on the grid nodes, clipped to the box.
        let dx = (x_range.1 - x_range.0) / (nx.max(2) - 1) as f64;
        let dy = (y_range.1 - y_range.0) / (ny.max(2) - 1) as f64;
        chart
            .draw_series(
                (0..ny)
                    .flat_map(|iy| (0..nx).map(move |ix| (ix, iy)))
                    .map(|(ix, iy)| {
                        let v = values[ix + nx * iy];
                        let mut h = if v.is_finite() { (v - lo) / span } else { 0.0 };
                        if !higher_is_better {
                            h = 1.0 - h;
                        }
                        let x = x_range.0 + ix as f64 * dx;
                        let y = y_range.0 + iy as f64 * dy;
                        let colour = ViridisRGB.get_color(h as f32);
                        Rectangle::new(
                            [
                                ((x - dx / 2.0).max(x_range.0), (y - dy / 2.0).max(y_range.0)),
                                ((x + dx / 2.0).min(x_range.1), (y + dy / 2.0).min(y_range.1)),
                            ],
                            colour.filled(),
                        )
                    }),
            )
            .map_err(s)?;
    } else {
        chart
            .draw_series(std::iter::once(Text::new(
                "no model map for this method",
                (
                    x_range.0 + 0.1 * (x_range.1 - x_range.0),
                    0.5 * (y_range.0 + y_range.1),
                ),
                ("sans-serif", 14),
            )))
            .map_err(s)?;
    }
    chart
        .draw_series(observations.iter().map(|o| {
            Circle::new(
                (o.position_m[0], o.position_m[1]),
                4,
                WHITE.filled().stroke_width(1),
            )
        }))
        .map_err(s)?;
    chart
        .draw_series(
            observations
                .iter()
                .map(|o| Circle::new((o.position_m[0], o.position_m[1]), 4, BLACK)),
        )
        .map_err(s)?;
    chart
        .draw_series(std::iter::once(Cross::new(
            (true_best_m[0], true_best_m[1]),
            7,
            GREEN.stroke_width(3),
        )))
        .map_err(s)?;
    if let Some(r) = recommended_m {
        chart
            .draw_series(std::iter::once(Cross::new(
                (r[0], r[1]),
                7,
                RED.stroke_width(3),
            )))
            .map_err(s)?;
    }
    Ok(())
}

/// `map.png`.
pub fn write_map(
    path: &Path,
    map: Option<&CompositionMap>,
    truth: &TruthGrid,
    observations: &[ObservationRecord],
    recommended_m: Option<[f64; 3]>,
) -> anyhow::Result<()> {
    let b = truth.search_box;
    let x = (b.min_m[0], b.max_m[0]);
    let y = (b.min_m[1], b.max_m[1]);
    render_png(path, (1200, 520), None, |root| {
        root.fill(&WHITE).map_err(s)?;
        let (left, right) = root.split_horizontally(600);
        let predicted = map.map(|m| m.predicted_best_over_z());
        heat_panel(
            &left,
            "planner's predicted D^c, best over z (bright = better)",
            x,
            y,
            map.map_or([2, 2], |m| [m.dims[0], m.dims[1]]),
            predicted.as_deref(),
            false,
            observations,
            recommended_m,
            truth.best_position_m,
        )?;
        heat_panel(
            &right,
            "true D^c, best over z (bright = better)",
            x,
            y,
            [truth.dims[0], truth.dims[1]],
            Some(&truth.min_over_z()),
            false,
            observations,
            recommended_m,
            truth.best_position_m,
        )
    })
}

/// `trajectory.png`.
pub fn write_trajectory(
    path: &Path,
    scene: &Scene,
    flight: &[PathPoint],
    observations: &[ObservationRecord],
    final_m: [f64; 3],
) -> anyhow::Result<()> {
    let b = scene.search_box;
    let mut xs: Vec<f64> = flight.iter().map(|p| p.position_m[0]).collect();
    let mut ys: Vec<f64> = flight.iter().map(|p| p.position_m[1]).collect();
    xs.extend(scene.people.iter().map(|p| p.position_m[0]));
    ys.extend(scene.people.iter().map(|p| p.position_m[1]));
    xs.extend([b.min_m[0], b.max_m[0]]);
    ys.extend([b.min_m[1], b.max_m[1]]);
    let range = |v: &[f64]| {
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        (lo - 0.4, hi + 0.4)
    };
    let (x0, x1) = range(&xs);
    let (y0, y1) = range(&ys);
    let z1 = flight
        .iter()
        .map(|p| p.position_m[2])
        .fold(b.max_m[2], f64::max)
        .max(scene.people.iter().map(|p| p.height_m).fold(0.0, f64::max))
        + 0.3;
    render_png(path, (1200, 560), None, |root| {
        root.fill(&WHITE).map_err(s)?;
        let (left, right) = root.split_horizontally(600);
        let mut plan = ChartBuilder::on(&left)
            .caption(
                "plan (x, y): path, observations, people",
                ("sans-serif", 16),
            )
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(46)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(s)?;
        plan.configure_mesh()
            .x_desc("x (m)")
            .y_desc("y (m)")
            .draw()
            .map_err(s)?;
        plan.draw_series(std::iter::once(Rectangle::new(
            [(b.min_m[0], b.min_m[1]), (b.max_m[0], b.max_m[1])],
            BLUE.mix(0.5).stroke_width(2),
        )))
        .map_err(s)?;
        plan.draw_series(scene.people.iter().map(|p| {
            Circle::new(
                (p.position_m[0], p.position_m[1]),
                8,
                RGBColor(200, 90, 40).filled(),
            )
        }))
        .map_err(s)?;
        plan.draw_series(std::iter::once(PathElement::new(
            flight
                .iter()
                .map(|p| (p.position_m[0], p.position_m[1]))
                .collect::<Vec<_>>(),
            BLACK.stroke_width(1),
        )))
        .map_err(s)?;
        plan.draw_series(
            observations
                .iter()
                .map(|o| Circle::new((o.position_m[0], o.position_m[1]), 3, BLUE.filled())),
        )
        .map_err(s)?;
        plan.draw_series(std::iter::once(Cross::new(
            (final_m[0], final_m[1]),
            7,
            RED.stroke_width(3),
        )))
        .map_err(s)?;

        let mut elevation = ChartBuilder::on(&right)
            .caption("elevation (x, z)", ("sans-serif", 16))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(46)
            .build_cartesian_2d(x0..x1, 0.0..z1)
            .map_err(s)?;
        elevation
            .configure_mesh()
            .x_desc("x (m)")
            .y_desc("z (m)")
            .draw()
            .map_err(s)?;
        elevation
            .draw_series(std::iter::once(Rectangle::new(
                [(b.min_m[0], b.min_m[2]), (b.max_m[0], b.max_m[2])],
                BLUE.mix(0.5).stroke_width(2),
            )))
            .map_err(s)?;
        elevation
            .draw_series(scene.people.iter().map(|p| {
                Rectangle::new(
                    [
                        (p.position_m[0] - p.width_m / 2.0, 0.0),
                        (p.position_m[0] + p.width_m / 2.0, p.height_m),
                    ],
                    RGBColor(200, 90, 40).mix(0.35).filled(),
                )
            }))
            .map_err(s)?;
        elevation
            .draw_series(std::iter::once(PathElement::new(
                flight
                    .iter()
                    .map(|p| (p.position_m[0], p.position_m[2]))
                    .collect::<Vec<_>>(),
                BLACK.stroke_width(1),
            )))
            .map_err(s)?;
        elevation
            .draw_series(
                observations
                    .iter()
                    .map(|o| Circle::new((o.position_m[0], o.position_m[2]), 3, BLUE.filled())),
            )
            .map_err(s)?;
        elevation
            .draw_series(std::iter::once(Cross::new(
                (final_m[0], final_m[2]),
                7,
                RED.stroke_width(3),
            )))
            .map_err(s)?;
        Ok(())
    })
}

/// The 2σ ellipse of a 2D Gaussian as a closed polyline in pixels.
fn ellipse_2sigma(mean: [f64; 2], cov: [[f64; 2]; 2]) -> Vec<(i32, i32)> {
    // Eigen-decomposition of the symmetric 2×2 covariance.
    let (a, b, c) = (cov[0][0], cov[0][1], cov[1][1]);
    let half_trace = 0.5 * (a + c);
    let root = (0.25 * (a - c) * (a - c) + b * b).sqrt();
    let l1 = (half_trace + root).max(0.0);
    let l2 = (half_trace - root).max(0.0);
    let angle = 0.5 * (2.0 * b).atan2(a - c);
    let (sa, ca) = angle.sin_cos();
    (0..=48)
        .map(|k| {
            let t = std::f64::consts::TAU * k as f64 / 48.0;
            let (st, ct) = t.sin_cos();
            let (ex, ey) = (2.0 * l1.sqrt() * ct, 2.0 * l2.sqrt() * st);
            (
                (mean[0] + ca * ex - sa * ey).round() as i32,
                (mean[1] + sa * ex + ca * ey).round() as i32,
            )
        })
        .collect()
}

/// `photo-plain.png`: the photo as the camera took it, nothing drawn on it
/// (for `skyframe reference --from-photo`).
pub fn write_plain_photo(path: &Path, frame: &CameraFrame) -> anyhow::Result<()> {
    let rgb = rgb_of(frame)?;
    write_png(path, &rgb, frame.width_px, frame.height_px)
}

/// The frame's pixels as RGB, checked against its size.
fn rgb_of(frame: &CameraFrame) -> anyhow::Result<Vec<u8>> {
    let (w, h) = (frame.width_px, frame.height_px);
    if frame.bgr.len() != w as usize * h as usize * 3 {
        anyhow::bail!("photo frame is {w}x{h} but holds {} bytes", frame.bgr.len());
    }
    Ok(frame
        .bgr
        .chunks_exact(3)
        .flat_map(|p| [p[2], p[1], p[0]])
        .collect())
}

/// `photo.png`.
pub fn write_photo(
    path: &Path,
    frame: &CameraFrame,
    detections: &Detections,
    mixture: Option<&Gmm2>,
    reference: &Gmm2,
) -> anyhow::Result<()> {
    let (w, h) = (frame.width_px, frame.height_px);
    let rgb = rgb_of(frame)?;
    render_png(path, (w, h), Some(rgb), |root| {
        for g in reference.components() {
            root.draw(&PathElement::new(
                ellipse_2sigma(g.mean_px, g.cov_px2),
                MAGENTA.stroke_width(2),
            ))
            .map_err(s)?;
        }
        for b in detections.boxes() {
            root.draw(&Rectangle::new(
                [
                    (b.u0_px.round() as i32, b.v0_px.round() as i32),
                    (b.u1_px.round() as i32, b.v1_px.round() as i32),
                ],
                GREEN.stroke_width(2),
            ))
            .map_err(s)?;
        }
        if let Some(mixture) = mixture {
            for g in mixture.components() {
                root.draw(&PathElement::new(
                    ellipse_2sigma(g.mean_px, g.cov_px2),
                    YELLOW.stroke_width(2),
                ))
                .map_err(s)?;
            }
        }
        // A dark band keeps the legend readable on the textured wall.
        root.draw(&Rectangle::new(
            [(0, 0), (w as i32, 28)],
            BLACK.mix(0.6).filled(),
        ))
        .map_err(s)?;
        root.draw(&Text::new(
            "green: detections   yellow: subject mixture (2 sigma)   magenta: reference (2 sigma)",
            (8, 8),
            ("sans-serif", 14).into_font().color(&WHITE),
        ))
        .map_err(s)?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_round_covariance_gives_a_circle_of_two_sigma() {
        let points = ellipse_2sigma([100.0, 50.0], [[25.0, 0.0], [0.0, 25.0]]);
        for (u, v) in points {
            let r = (f64::from(u) - 100.0).hypot(f64::from(v) - 50.0);
            assert!((r - 10.0).abs() <= 0.75, "{r}");
        }
        // A tilted covariance: the long axis follows the correlation.
        let points = ellipse_2sigma([0.0, 0.0], [[4.0, 3.0], [3.0, 4.0]]);
        let far = points.iter().max_by_key(|(u, v)| u * u + v * v).unwrap();
        assert!(far.0 * far.1 > 0, "{far:?}");
    }
}
