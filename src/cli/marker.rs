//! `skyframe marker [--dictionary NAME] [--id N] [--size-m S] [--dpi D] --out FILE.png`:
//! the world-origin marker as a sheet to print at true scale
//! (`skyframe_slam_lite::sheet`). The PNG carries its resolution (pHYs), and
//! the sheet itself says the dictionary, id, size and DPI, so a printout can
//! be checked with a ruler. docs/first-flight.md tells where to lay it.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use skyframe_slam_lite::ArucoDictionary;
use skyframe_slam_lite::sheet::marker_sheet;

#[derive(Debug, Args)]
pub struct MarkerArgs {
    /// OpenCV ArUco dictionary name.
    #[arg(long, value_name = "NAME", default_value = "DICT_4X4_50")]
    dictionary: String,
    /// The marker's id in the dictionary (the world-origin marker is id 0 by default).
    #[arg(long, value_name = "N", default_value_t = 0)]
    id: i32,
    /// Side of the marker's black square, metres (what `[slam] marker_size_m` says).
    #[arg(long, value_name = "S", default_value_t = 0.20)]
    size_m: f64,
    /// The printer's resolution, dots per inch.
    #[arg(long, value_name = "D", default_value_t = 300.0)]
    dpi: f64,
    /// The sheet to write (PNG).
    #[arg(long, value_name = "FILE.png")]
    out: PathBuf,
}

pub fn run(args: MarkerArgs) -> anyhow::Result<()> {
    let dictionary: ArucoDictionary = args.dictionary.parse().context("--dictionary")?;
    let sheet =
        marker_sheet(dictionary, args.id, args.size_m, args.dpi).context("the marker sheet")?;
    let (width, height) = (sheet.width_px, sheet.height_px);
    let bytes = sheet.grey_bytes().context("the sheet's pixels")?;
    let file = std::fs::File::create(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), width, height);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(png::BitDepth::Eight);
    // pHYs: pixels per metre, so print dialogs and viewers know the true size.
    let per_m = (args.dpi / 0.0254).round() as u32;
    encoder.set_pixel_dims(Some(png::PixelDimensions {
        xppu: per_m,
        yppu: per_m,
        unit: png::Unit::Meter,
    }));
    let write = |e: png::EncodingError| anyhow::anyhow!("writing {}: {e}", args.out.display());
    let mut writer = encoder.write_header().map_err(write)?;
    writer.write_image_data(&bytes).map_err(write)?;
    writer.finish().map_err(write)?;
    let paper = match sheet.paper {
        Some(paper) => format!("fits {paper} paper"),
        None => "larger than A0: print it in tiles or at a print shop".to_owned(),
    };
    println!(
        "{} id {} with a {:.1} mm black square: {} ({} × {} px at {:.0} DPI, sheet {:.0} × {:.0} mm, {paper}). \
         Print at 100 % (no fit to page) and check the square with a ruler.",
        dictionary.name(),
        args.id,
        args.size_m * 1000.0,
        args.out.display(),
        width,
        height,
        args.dpi,
        sheet.sheet_mm[0],
        sheet.sheet_mm[1]
    );
    Ok(())
}
