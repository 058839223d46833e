//! A printable marker sheet: the world-origin marker at true scale for a
//! printer's resolution, with its facts printed on the sheet.
//!
//! Contract: the marker's black square is `round(size_m / 0.0254 · dpi)`
//! pixels (at most half a pixel off the true size), centred on the sheet
//! both ways (the text bands above and below are of equal height), inside a
//! white quiet zone of at least one marker cell and 10 mm. The sheet's top
//! edge is the marker's top: it faces the world's +y when the sheet lies face
//! up with the marker frame equal to the world's (docs/slam-lite.md). The
//! sheet is 8-bit grey; its physical size and the smallest ISO paper it fits
//! are given so the caller can tell the user how to print it.

use opencv::core::{self, Mat, Point, Rect, Scalar};
use opencv::prelude::*;
use opencv::{aruco, imgproc};

use crate::error::OpenCvContext;
use crate::{ArucoDictionary, SlamError};

const MM_PER_INCH: f64 = 25.4;
/// Printer resolutions accepted, dots per inch.
pub const DPI_RANGE: (f64, f64) = (72.0, 1200.0);
/// Marker sides accepted, metres.
pub const SIZE_RANGE_M: (f64, f64) = (0.02, 1.0);
/// The quiet zone is at least this wide, mm (and at least one marker cell).
const MIN_QUIET_MM: f64 = 10.0;
/// Each text band's height, mm.
const BAND_MM: f64 = 14.0;
/// Text height, mm.
const TEXT_MM: f64 = 3.5;
/// ISO paper sizes, portrait, mm (smallest first).
const PAPERS: &[(&str, f64, f64)] = &[
    ("A5", 148.0, 210.0),
    ("A4", 210.0, 297.0),
    ("A3", 297.0, 420.0),
    ("A2", 420.0, 594.0),
    ("A1", 594.0, 841.0),
    ("A0", 841.0, 1189.0),
];
/// Printers leave this much unprinted at each paper edge, mm.
const PRINTER_MARGIN_MM: f64 = 5.0;

/// A marker sheet ready to print.
pub struct MarkerSheet {
    /// 8-bit grey, one channel, `width_px` × `height_px`.
    pub image: Mat,
    pub width_px: u32,
    pub height_px: u32,
    pub dpi: f64,
    /// The black square's side, pixels (and, at `dpi`, `size_m`).
    pub marker_px: i32,
    /// The black square's top-left pixel.
    pub marker_origin_px: [i32; 2],
    /// The sheet's width and height, mm.
    pub sheet_mm: [f64; 2],
    /// The smallest ISO paper (portrait) that holds the sheet inside a
    /// printer's margins, or `None` when even A0 is too small.
    pub paper: Option<&'static str>,
}

impl MarkerSheet {
    /// The sheet's pixels, row by row, one byte each.
    pub fn grey_bytes(&self) -> Result<Vec<u8>, SlamError> {
        let mut continuous = Mat::default();
        self.image.copy_to(&mut continuous).call("Mat::copy_to")?;
        Ok(continuous.data_bytes().call("Mat::data_bytes")?.to_vec())
    }
}

fn mm_to_px(mm: f64, dpi: f64) -> i32 {
    (mm / MM_PER_INCH * dpi).round() as i32
}

/// The sheet for marker `id` of `dictionary` with a black square of `size_m` at `dpi`.
pub fn marker_sheet(
    dictionary: ArucoDictionary,
    id: i32,
    size_m: f64,
    dpi: f64,
) -> Result<MarkerSheet, SlamError> {
    let setting = |field, expected, value| SlamError::InvalidSheetSetting {
        field,
        expected,
        value,
    };
    if !(size_m.is_finite() && (SIZE_RANGE_M.0..=SIZE_RANGE_M.1).contains(&size_m)) {
        return Err(setting("size_m", "a side of 0.02 to 1.0 m", size_m));
    }
    if !(dpi.is_finite() && (DPI_RANGE.0..=DPI_RANGE.1).contains(&dpi)) {
        return Err(setting("dpi", "72 to 1200 dots per inch", dpi));
    }
    if !(0..dictionary.size()).contains(&id) {
        return Err(setting(
            "id",
            "an id of the dictionary (0 to its size - 1)",
            f64::from(id),
        ));
    }
    let dict = dictionary.load()?;
    let cells = dict.marker_size() + 2;
    let marker_px = mm_to_px(size_m * 1000.0, dpi);
    let cell_px = marker_px / cells;
    let quiet_px = cell_px.max(mm_to_px(MIN_QUIET_MM, dpi));
    let band_px = mm_to_px(BAND_MM, dpi);
    let width_px = marker_px + 2 * quiet_px;
    let height_px = marker_px + 2 * quiet_px + 2 * band_px;
    let mut image =
        Mat::new_rows_cols_with_default(height_px, width_px, core::CV_8UC1, Scalar::all(255.0))
            .call("Mat::new_rows_cols_with_default")?;
    let origin = [quiet_px, band_px + quiet_px];
    let mut marker_image = Mat::default();
    aruco::draw_marker(&dict, id, marker_px, &mut marker_image, 1).call("aruco::drawMarker")?;
    let mut roi = Mat::roi_mut(
        &mut image,
        Rect::new(origin[0], origin[1], marker_px, marker_px),
    )
    .call("Mat::roi_mut")?;
    marker_image.copy_to(&mut roi).call("Mat::copy_to")?;
    let sheet_mm = [
        f64::from(width_px) / dpi * MM_PER_INCH,
        f64::from(height_px) / dpi * MM_PER_INCH,
    ];
    let top = format!(
        "skyframe world marker: {} id {id}. This edge up (upright), or towards +y (on the floor).",
        dictionary.name()
    );
    let bottom = format!(
        "Black square {:.1} mm at {dpi:.0} DPI. Print at 100 % (no fit to page), then measure it.",
        size_m * 1000.0
    );
    put_centred(&mut image, &top, band_px / 2, dpi)?;
    put_centred(&mut image, &bottom, height_px - band_px / 2, dpi)?;
    let paper = PAPERS
        .iter()
        .find(|(_, w, h)| {
            sheet_mm[0] + 2.0 * PRINTER_MARGIN_MM <= *w
                && sheet_mm[1] + 2.0 * PRINTER_MARGIN_MM <= *h
        })
        .map(|(name, _, _)| *name);
    Ok(MarkerSheet {
        image,
        // Both are sums of positive pixel counts.
        width_px: width_px.unsigned_abs(),
        height_px: height_px.unsigned_abs(),
        dpi,
        marker_px,
        marker_origin_px: origin,
        sheet_mm,
        paper,
    })
}

/// `text` in black, centred on row `centre_row`, shrunk to the sheet's width.
fn put_centred(image: &mut Mat, text: &str, centre_row: i32, dpi: f64) -> Result<(), SlamError> {
    let font = imgproc::FONT_HERSHEY_SIMPLEX;
    let thickness = (dpi / 150.0).round().max(1.0) as i32;
    let mut baseline = 0;
    let unit = imgproc::get_text_size(text, font, 1.0, thickness, &mut baseline)
        .call("imgproc::getTextSize")?;
    let wanted_px = f64::from(mm_to_px(TEXT_MM, dpi));
    let fit = 0.95 * f64::from(image.cols()) / f64::from(unit.width.max(1));
    let scale = (wanted_px / f64::from(unit.height.max(1))).min(fit);
    let size = imgproc::get_text_size(text, font, scale, thickness, &mut baseline)
        .call("imgproc::getTextSize")?;
    imgproc::put_text(
        image,
        text,
        Point::new(
            (image.cols() - size.width) / 2,
            centre_row + size.height / 2,
        ),
        font,
        scale,
        Scalar::all(0.0),
        thickness,
        imgproc::LINE_AA,
        false,
    )
    .call("imgproc::putText")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_black_square_has_the_true_size_and_sits_in_the_centre() {
        let sheet = marker_sheet(ArucoDictionary::DEFAULT, 0, 0.20, 300.0).unwrap();
        // 0.2 m at 300 DPI = 2362.2 px.
        assert_eq!(sheet.marker_px, 2362);
        let (w, h) = (sheet.image.cols(), sheet.image.rows());
        let [x0, y0] = sheet.marker_origin_px;
        assert_eq!(2 * x0 + sheet.marker_px, w);
        assert_eq!(2 * y0 + sheet.marker_px, h);
        // The marker's outer border is black on all four sides, the quiet zone white.
        let px = |x: i32, y: i32| *sheet.image.at_2d::<u8>(y, x).unwrap();
        let mid = y0 + sheet.marker_px / 2;
        assert_eq!(px(x0, mid), 0);
        assert_eq!(px(x0 + sheet.marker_px - 1, mid), 0);
        assert_eq!(px(x0 - 1, mid), 255);
        assert_eq!(px(x0 + sheet.marker_px, mid), 255);
        assert!((sheet.sheet_mm[0] - f64::from(w) / 300.0 * 25.4).abs() < 1e-9);
        // 200 mm plus two 33 mm quiet zones needs A3.
        assert_eq!(sheet.paper, Some("A3"));
        let small = marker_sheet(ArucoDictionary::DEFAULT, 3, 0.15, 150.0).unwrap();
        assert_eq!(small.paper, Some("A4"));
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        for (id, size_m, dpi, field) in [
            (0, 0.0, 300.0, "size_m"),
            (0, f64::NAN, 300.0, "size_m"),
            (0, 0.2, 1e9, "dpi"),
            (50, 0.2, 300.0, "id"),
            (-1, 0.2, 300.0, "id"),
        ] {
            let error = marker_sheet(ArucoDictionary::DEFAULT, id, size_m, dpi)
                .err()
                .unwrap();
            assert!(error.to_string().contains(field), "{error}");
        }
    }
}
