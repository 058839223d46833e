//! The photos a Bebop flight brought home, and their metadata files.
//!
//! Contract: the driver downloads each photo the drone reports taken on its
//! own thread (`skyframe_bebop::media`); the Bebop backend collects the
//! outcomes in a [`PhotoLog`] (logged as they come), and after the flight
//! the daemon writes one metadata file per photo saved, `<photo>.json` next
//! to it, joining the download's facts (file, bytes, SHA-256, ms from
//! `PictureEventChanged` to the file on disk) with the mission's
//! ([`PhotoFacts`]: mission time, viewpoint, D^c, reference). The photos go
//! to `[backend.bebop.media] local_dir`, or `<recording stem>-photos/`
//! beside the recording, or `photos/` when the run records nothing
//! ([`photos_dir`]). None of it enters the loop's inputs: a replay is
//! unchanged by a photo arriving or not.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};

use serde::Serialize;
use skyframe_bebop::media::{PhotoReport, StoredPhoto};

use crate::logic::PhotoFacts;

/// What became of one photo the drone reported.
#[derive(Debug, Clone, PartialEq)]
pub struct PhotoRecord {
    /// From the drone's `PictureEventChanged` to the file saved (or the
    /// failure known), ms.
    pub event_to_saved_ms: f64,
    /// The photos saved, or why none was.
    pub result: Result<Vec<StoredPhoto>, String>,
}

/// The photo outcomes of one flight, shared by the backend and the daemon.
#[derive(Debug, Clone, Default)]
pub struct PhotoLog(Arc<Mutex<Vec<PhotoRecord>>>);

impl PhotoLog {
    fn lock(&self) -> MutexGuard<'_, Vec<PhotoRecord>> {
        // Plain values: a poisoned lock still holds usable records.
        self.0
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Log the driver's reports and keep them.
    pub fn add(&self, reports: Vec<PhotoReport>) {
        for report in reports {
            let result = match report.result {
                Ok(stored) => {
                    for photo in &stored {
                        tracing::info!(
                            path = %photo.path.display(),
                            bytes = photo.bytes,
                            ms_after_event = report.elapsed_ms,
                            "photo saved"
                        );
                    }
                    Ok(stored)
                }
                Err(error) => {
                    tracing::error!(%error, "the photo did not come home (the flight goes on; `skyframe fetch-photos --config FILE` tries again later)");
                    Err(error.to_string())
                }
            };
            self.lock().push(PhotoRecord {
                event_to_saved_ms: report.elapsed_ms,
                result,
            });
        }
    }

    /// Every record so far.
    pub fn records(&self) -> Vec<PhotoRecord> {
        self.lock().clone()
    }
}

/// Where a flight's photos go: `configured` (`[backend.bebop.media]
/// local_dir`) when set, else `<recording stem>-photos/` beside the
/// recording, else `photos/`.
pub fn photos_dir(configured: &str, record: Option<&Path>) -> PathBuf {
    if !configured.is_empty() {
        return PathBuf::from(configured);
    }
    match record {
        Some(record) => {
            let stem = record
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "flight".into());
            record.with_file_name(format!("{stem}-photos"))
        }
        None => PathBuf::from("photos"),
    }
}

/// The metadata file of one photo.
#[derive(Debug, Serialize)]
struct Metadata<'a> {
    file: &'a str,
    bytes: u64,
    sha256: &'a str,
    /// From `PictureEventChanged` to the file on disk.
    downloaded_ms_after_event: f64,
    /// The mission's facts; absent when the mission has none (the run
    /// ended without its photo counted).
    #[serde(flatten)]
    mission: Option<&'a PhotoFacts>,
}

/// Write `<photo>.json` next to the photo; its path.
#[expect(
    clippy::disallowed_methods,
    reason = "the daemon writes its flight's files"
)]
pub fn write_metadata(
    photo: &StoredPhoto,
    event_to_saved_ms: f64,
    facts: Option<&PhotoFacts>,
) -> std::io::Result<PathBuf> {
    let path = photo.path.with_file_name(format!("{}.json", photo.name));
    let json = serde_json::to_string_pretty(&Metadata {
        file: &photo.name,
        bytes: photo.bytes,
        sha256: &photo.sha256,
        downloaded_ms_after_event: event_to_saved_ms,
        mission: facts,
    })
    .map_err(std::io::Error::other)?;
    std::fs::write(&path, json + "\n")?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn photos_go_beside_the_recording_unless_configured() {
        assert_eq!(
            photos_dir("", Some(Path::new("out/flight.mcap"))),
            PathBuf::from("out/flight-photos")
        );
        assert_eq!(photos_dir("", None), PathBuf::from("photos"));
        assert_eq!(
            photos_dir("/data/shots", Some(Path::new("out/flight.mcap"))),
            PathBuf::from("/data/shots")
        );
    }

    #[test]
    #[expect(clippy::disallowed_methods, reason = "a test reads the file it checks")]
    fn metadata_names_the_file_and_the_mission_facts() {
        let dir = tempfile::tempdir().unwrap();
        let photo =
            skyframe_bebop::media::save_photo(dir.path(), "Bebop_2_x.jpg", b"jpeg").unwrap();
        let facts = PhotoFacts {
            mission_time_s: 41.2,
            viewpoint_m: Some([-0.5, -0.05, 1.4]),
            dc: Some(0.12),
            reference: "rule-of-thirds".into(),
        };
        let path = write_metadata(&photo, 180.0, Some(&facts)).unwrap();
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(json["file"], "Bebop_2_x.jpg");
        assert_eq!(json["bytes"], 4);
        assert_eq!(json["sha256"], skyframe_bebop::media::sha256_hex(b"jpeg"));
        assert_eq!(json["mission_time_s"], 41.2);
        assert_eq!(json["reference"], "rule-of-thirds");
        assert_eq!(json["dc"], 0.12);
        assert_eq!(path, dir.path().join("Bebop_2_x.jpg.json"));
    }
}
