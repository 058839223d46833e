//! The drone's media store over FTP, the controller's side: list the media
//! folder, download photos, save them with their size and SHA-256.
//!
//! Contract (facts in docs/bebop.md, "Photos"): the Bebop 2 serves its
//! media store over anonymous FTP on the handshake reply's `c2d_user_port`
//! (21), photos as JPEG files in `internal_000/Bebop_2/media`, named by the
//! drone's clock (`Bebop_2_<date>T<time>+0000_<id>.jpg`), so a later photo
//! sorts after an earlier one. [`MediaClient`] opens one FTP session per
//! operation (connect timeout, read timeout on the control and the data
//! connection) and retries a failed operation `attempts` times,
//! `retry_wait_ms` apart. Every failure is a [`MediaError`] that says what
//! failed and where: the connection refused or timed out, the connection
//! lost mid-transfer, the file missing, no new photo in the folder, the
//! store full (the drone's own `memoryFull`), the local file not written.
//! A name the drone lists is used only when it is a plain file name (no
//! path, no `..`), so a listing cannot write outside the local folder.
//! [`PhotoWorker`] is the driver's thread that downloads each photo the drone
//! reports taken, never on the loop or the UDP timer thread.

use std::collections::BTreeSet;
use std::io::Write;
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use sha2::{Digest, Sha256};
use suppaftp::FtpStream;
use suppaftp::types::{FileType, FtpError};

use crate::event::{PictureEvent, PictureEventError};

/// The FTP port a Bebop 2 announces as `c2d_user_port`.
pub const DEFAULT_FTP_PORT: u16 = 21;
/// The Bebop 2's media folder, relative to the FTP root.
pub const BEBOP2_MEDIA_FOLDER: &str = "internal_000/Bebop_2/media";

/// How to reach the media store and where photos go (`[backend.bebop.media]`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MediaConfig {
    /// Download each photo the drone reports taken.
    pub download: bool,
    /// The drone's FTP port; 0 = the handshake reply's `c2d_user_port`
    /// (21 when the reply names none).
    pub ftp_port: u16,
    /// The media folder on the drone, relative to the FTP root.
    pub folder: String,
    pub connect_timeout_ms: u64,
    /// Longest wait for any reply or data once connected.
    pub io_timeout_ms: u64,
    /// Tries of one download (or listing) before it is reported failed.
    pub attempts: u32,
    pub retry_wait_ms: u64,
    /// Where photos are saved; empty = beside the recording
    /// (`<recording stem>-photos/`), or `photos/` when the run records nothing.
    pub local_dir: String,
}

impl Default for MediaConfig {
    fn default() -> Self {
        Self {
            download: true,
            ftp_port: 0,
            folder: BEBOP2_MEDIA_FOLDER.into(),
            connect_timeout_ms: 2000,
            io_timeout_ms: 3000,
            attempts: 3,
            retry_wait_ms: 300,
            local_dir: String::new(),
        }
    }
}

impl MediaConfig {
    pub fn validate(&self) -> Result<(), MediaError> {
        for (field, value) in [
            ("connect_timeout_ms", self.connect_timeout_ms),
            ("io_timeout_ms", self.io_timeout_ms),
            ("attempts", u64::from(self.attempts)),
        ] {
            if value == 0 {
                return Err(MediaError::Config {
                    field,
                    reason: "must be positive".into(),
                });
            }
        }
        if self.folder.split('/').any(|part| part == "..") {
            return Err(MediaError::Config {
                field: "folder",
                reason: format!("{:?} must not climb with `..`", self.folder),
            });
        }
        Ok(())
    }

    /// The FTP port to use when the drone's handshake announced `announced`.
    pub fn port(&self, announced: Option<u16>) -> u16 {
        match self.ftp_port {
            0 => announced.unwrap_or(DEFAULT_FTP_PORT),
            port => port,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum MediaError {
    #[error("[backend.bebop.media] {field}: {reason}")]
    Config { field: &'static str, reason: String },
    #[error("cannot connect to the drone's media store (FTP {address}): {reason}")]
    Connect { address: SocketAddr, reason: String },
    #[error(
        "the connection to the drone's media store (FTP {address}) was lost while {doing}: {reason}"
    )]
    Lost {
        address: SocketAddr,
        doing: String,
        reason: String,
    },
    #[error("the drone's media store (FTP {address}) refused {doing}: {reply}")]
    Refused {
        address: SocketAddr,
        doing: String,
        reply: String,
    },
    #[error("the photo {name} is missing from the drone's media folder {folder}")]
    FileMissing { name: String, folder: String },
    #[error("no new photo in the drone's media folder {folder} after {attempts} tries")]
    NoNewPhoto { folder: String, attempts: u32 },
    #[error("the drone did not take the photo: its storage is full (memoryFull)")]
    StoreFull,
    #[error("the drone did not take the photo: {error:?}")]
    PictureFailed { error: PictureEventError },
    #[error("cannot save the photo to {path}: {source}")]
    Save {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

impl MediaError {
    /// Whether another try may succeed (the drone may still be writing the
    /// file, the Wi-Fi may come back).
    fn retryable(&self) -> bool {
        matches!(
            self,
            MediaError::Connect { .. }
                | MediaError::Lost { .. }
                | MediaError::FileMissing { .. }
                | MediaError::NoNewPhoto { .. }
        )
    }
}

/// A photo saved on the controller's side.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct StoredPhoto {
    /// The file name, as on the drone.
    pub name: String,
    pub path: PathBuf,
    pub bytes: u64,
    /// SHA-256 of the bytes, lower-case hex.
    pub sha256: String,
}

/// `name` as a plain file name (the last path segment of what NLST listed),
/// or `None` for anything that could leave the folder.
pub fn plain_file_name(listed: &str) -> Option<&str> {
    let name = listed.rsplit('/').next()?.trim();
    let ok = !name.is_empty()
        && name != "."
        && name != ".."
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '+' | '.'));
    ok.then_some(name)
}

/// Whether a listed name is a photo (a JPEG).
fn is_photo(name: &str) -> bool {
    let lower = name.to_ascii_lowercase();
    lower.ends_with(".jpg") || lower.ends_with(".jpeg")
}

/// The drone's media store at one address.
#[derive(Debug, Clone)]
pub struct MediaClient {
    address: SocketAddr,
    config: MediaConfig,
}

impl MediaClient {
    pub fn new(address: SocketAddr, config: MediaConfig) -> Result<Self, MediaError> {
        config.validate()?;
        Ok(Self { address, config })
    }

    pub fn address(&self) -> SocketAddr {
        self.address
    }

    pub fn config(&self) -> &MediaConfig {
        &self.config
    }

    fn lost(&self, doing: &str) -> impl Fn(FtpError) -> MediaError + '_ {
        let doing = doing.to_string();
        move |error| match error {
            FtpError::UnexpectedResponse(reply) => MediaError::Refused {
                address: self.address,
                doing: doing.clone(),
                reply: format!(
                    "{} {}",
                    reply.status.code(),
                    String::from_utf8_lossy(&reply.body).trim()
                ),
            },
            other => MediaError::Lost {
                address: self.address,
                doing: doing.clone(),
                reason: other.to_string(),
            },
        }
    }

    /// One logged-in session in binary mode, in the media folder.
    #[expect(
        clippy::disallowed_methods,
        reason = "the Bebop driver owns the drone's link, its media store included"
    )]
    fn session(&self) -> Result<FtpStream, MediaError> {
        let connect = Duration::from_millis(self.config.connect_timeout_ms);
        let io_timeout = Duration::from_millis(self.config.io_timeout_ms);
        let stream = TcpStream::connect_timeout(&self.address, connect).map_err(|e| {
            MediaError::Connect {
                address: self.address,
                reason: e.to_string(),
            }
        })?;
        let timeouts = move |s: &TcpStream| {
            s.set_read_timeout(Some(io_timeout))
                .and_then(|()| s.set_write_timeout(Some(io_timeout)))
        };
        timeouts(&stream).map_err(|e| MediaError::Connect {
            address: self.address,
            reason: e.to_string(),
        })?;
        let mut ftp = FtpStream::connect_with_stream(stream)
            .map_err(|e| MediaError::Connect {
                address: self.address,
                reason: format!("no FTP greeting: {e}"),
            })?
            // Each data connection gets the same timeouts as the control one.
            .passive_stream_builder(move |address| {
                let data = TcpStream::connect_timeout(&address, connect)
                    .map_err(FtpError::ConnectionError)?;
                timeouts(&data).map_err(FtpError::ConnectionError)?;
                Ok(data)
            });
        ftp.login("anonymous", "")
            .map_err(self.lost("the anonymous login"))?;
        ftp.transfer_type(FileType::Binary)
            .map_err(self.lost("binary mode"))?;
        ftp.cwd(&self.config.folder)
            .map_err(self.lost(&format!("entering {}", self.config.folder)))?;
        Ok(ftp)
    }

    /// The photos in the media folder, by name (plain names only).
    pub fn list(&self) -> Result<BTreeSet<String>, MediaError> {
        let mut ftp = self.session()?;
        let listed = ftp
            .nlst(None)
            .map_err(self.lost(&format!("listing {}", self.config.folder)))?;
        let _ = ftp.quit();
        Ok(listed
            .iter()
            .filter_map(|line| plain_file_name(line))
            .filter(|name| is_photo(name))
            .map(str::to_string)
            .collect())
    }

    /// The bytes of one photo.
    pub fn fetch(&self, name: &str) -> Result<Vec<u8>, MediaError> {
        let mut ftp = self.session()?;
        let bytes = ftp.retr_as_buffer(name).map_err(|error| match error {
            FtpError::UnexpectedResponse(reply)
                if reply.status == suppaftp::Status::FileUnavailable =>
            {
                MediaError::FileMissing {
                    name: name.to_string(),
                    folder: self.config.folder.clone(),
                }
            }
            other => self.lost(&format!("downloading {name}"))(other),
        })?;
        let _ = ftp.quit();
        Ok(bytes.into_inner())
    }

    /// `op` up to `attempts` times while its error is retryable.
    pub fn with_retries<T>(
        &self,
        mut op: impl FnMut() -> Result<T, MediaError>,
    ) -> Result<T, MediaError> {
        let mut tries = 1;
        loop {
            match op() {
                Err(error) if error.retryable() && tries < self.config.attempts => {
                    tracing::debug!(%error, tries, "media store: trying again");
                    tries += 1;
                    std::thread::sleep(Duration::from_millis(self.config.retry_wait_ms));
                }
                result => return result,
            }
        }
    }

    /// Download every photo whose name is not in `known` into `dir`, with
    /// retries; an empty difference is [`MediaError::NoNewPhoto`] (tried
    /// again: the drone may not have finished writing). `known = None`
    /// (no listing from before the photo) takes the newest photo by name.
    pub fn download_new(
        &self,
        known: Option<&BTreeSet<String>>,
        dir: &Path,
    ) -> Result<Vec<StoredPhoto>, MediaError> {
        let names = self.with_retries(|| {
            let listed = self.list()?;
            let new: Vec<String> = match known {
                Some(known) => listed.difference(known).cloned().collect(),
                None => listed.last().cloned().into_iter().collect(),
            };
            if new.is_empty() {
                return Err(MediaError::NoNewPhoto {
                    folder: self.config.folder.clone(),
                    attempts: self.config.attempts,
                });
            }
            Ok(new)
        })?;
        names
            .iter()
            .map(|name| {
                let bytes = self.with_retries(|| self.fetch(name))?;
                save_photo(dir, name, &bytes)
            })
            .collect()
    }

    /// Download every photo on the drone that `dir` does not have yet (by
    /// name), with retries: what `skyframe fetch-photos` does.
    ///
    /// `progress(done, total, name)` is called before each download (and
    /// once with `done == total` at the end), for a progress display.
    pub fn download_missing(
        &self,
        dir: &Path,
        progress: &mut dyn FnMut(usize, usize, &str),
    ) -> Result<Vec<StoredPhoto>, MediaError> {
        let listed = self.with_retries(|| self.list())?;
        let missing: Vec<String> = listed
            .into_iter()
            .filter(|name| !local_photo_exists(dir, name))
            .collect();
        let mut stored = Vec::new();
        for (done, name) in missing.iter().enumerate() {
            progress(done, missing.len(), name);
            let bytes = self.with_retries(|| self.fetch(name))?;
            stored.push(save_photo(dir, name, &bytes)?);
        }
        progress(missing.len(), missing.len(), "");
        Ok(stored)
    }
}

#[expect(
    clippy::disallowed_methods,
    reason = "the Bebop driver saves the photos it downloads from the drone"
)]
fn local_photo_exists(dir: &Path, name: &str) -> bool {
    std::fs::metadata(dir.join(name)).is_ok_and(|m| m.is_file())
}

/// Lower-case hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Write `bytes` as `dir/name` (through a temporary file renamed into
/// place, so a half-written photo never carries the photo's name).
#[expect(
    clippy::disallowed_methods,
    reason = "the Bebop driver saves the photos it downloads from the drone"
)]
pub fn save_photo(dir: &Path, name: &str, bytes: &[u8]) -> Result<StoredPhoto, MediaError> {
    let path = dir.join(name);
    let save = |source| MediaError::Save {
        path: path.clone(),
        source,
    };
    std::fs::create_dir_all(dir).map_err(save)?;
    let partial = dir.join(format!(".{name}.part"));
    let mut file = std::fs::File::create(&partial).map_err(save)?;
    file.write_all(bytes)
        .and_then(|()| file.sync_all())
        .map_err(save)?;
    drop(file);
    std::fs::rename(&partial, &path).map_err(save)?;
    Ok(StoredPhoto {
        name: name.to_string(),
        path,
        bytes: bytes.len() as u64,
        sha256: sha256_hex(bytes),
    })
}

/// What became of one photo the drone reported.
#[derive(Debug)]
pub struct PhotoReport {
    /// When the driver heard `PictureEventChanged`.
    pub event_at: Instant,
    /// From that event to the photo saved (or the failure known), ms.
    pub elapsed_ms: f64,
    pub result: Result<Vec<StoredPhoto>, MediaError>,
}

/// What the worker is handed, in order.
#[derive(Debug)]
enum PictureNews {
    /// The drone's `PictureEventChanged`, heard at `at` (from the timer thread).
    Event {
        at: Instant,
        event: PictureEvent,
        error: PictureEventError,
    },
    /// Finish what came before, then stop (from the driver; the timer
    /// thread may still hold its sender, so the channel's end cannot say it).
    Finish,
}

/// The timer thread's end of the worker: never blocks.
#[derive(Debug, Clone)]
pub struct PictureEvents(Sender<PictureNews>);

impl PictureEvents {
    /// The drone's `PictureEventChanged`, heard at `at`.
    pub fn report(&self, at: Instant, event: PictureEvent, error: PictureEventError) {
        // A worker that has stopped has nothing left to do with it.
        let _ = self.0.send(PictureNews::Event { at, event, error });
    }
}

/// The driver's photo thread: a listing at start (what was on the drone
/// before), then one download per photo the drone reports taken.
pub struct PhotoWorker {
    events: Option<PictureEvents>,
    reports: Arc<Mutex<Vec<PhotoReport>>>,
    thread: Option<JoinHandle<()>>,
}

fn lock(reports: &Mutex<Vec<PhotoReport>>) -> MutexGuard<'_, Vec<PhotoReport>> {
    // Plain values: a poisoned lock still holds usable reports.
    reports
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl PhotoWorker {
    /// Start the thread; photos go to `dir`.
    pub fn spawn(client: MediaClient, dir: PathBuf) -> std::io::Result<Self> {
        let (tx, rx) = channel();
        let reports = Arc::new(Mutex::new(Vec::new()));
        let out = Arc::clone(&reports);
        let thread = std::thread::Builder::new()
            .name("bebop-photos".into())
            .spawn(move || photo_thread(&client, &dir, &rx, &out))?;
        Ok(Self {
            events: Some(PictureEvents(tx)),
            reports,
            thread: Some(thread),
        })
    }

    /// The sender for the timer thread.
    pub fn events(&self) -> Option<PictureEvents> {
        self.events.clone()
    }

    /// The reports since the last call.
    pub fn take_reports(&self) -> Vec<PhotoReport> {
        std::mem::take(&mut *lock(&self.reports))
    }

    /// Wait for the downloads under way (each bounded by its timeouts and
    /// tries), then stop the thread; the reports not yet taken.
    pub fn finish(mut self) -> Vec<PhotoReport> {
        self.stop();
        self.take_reports()
    }

    fn stop(&mut self) {
        if let Some(events) = self.events.take() {
            // A worker that has already stopped needs no telling.
            let _ = events.0.send(PictureNews::Finish);
        }
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl Drop for PhotoWorker {
    fn drop(&mut self) {
        self.stop();
    }
}

fn photo_thread(
    client: &MediaClient,
    dir: &Path,
    news: &Receiver<PictureNews>,
    reports: &Mutex<Vec<PhotoReport>>,
) {
    // What was on the drone before any photo of this flight: one try, a
    // drone without FTP must not hold up the first photo's download.
    let mut known = match client.list() {
        Ok(names) => Some(names),
        Err(error) => {
            tracing::warn!(%error, "media store not reachable at start; photos will be downloaded by name order");
            None
        }
    };
    // Ends on `Finish`, or when every sender is gone.
    while let Ok(PictureNews::Event { at, event, error }) = news.recv() {
        let result = match (event, error) {
            (PictureEvent::Taken, _) => client.download_new(known.as_ref(), dir),
            (PictureEvent::Failed, PictureEventError::MemoryFull) => Err(MediaError::StoreFull),
            (PictureEvent::Failed, error) => Err(MediaError::PictureFailed { error }),
        };
        if let (Ok(stored), Some(known)) = (&result, known.as_mut()) {
            known.extend(stored.iter().map(|p| p.name.clone()));
        }
        match &result {
            Ok(stored) => {
                for photo in stored {
                    tracing::info!(path = %photo.path.display(), bytes = photo.bytes, "photo downloaded from the drone");
                }
            }
            Err(error) => tracing::error!(%error, "photo not downloaded"),
        }
        lock(reports).push(PhotoReport {
            event_at: at,
            elapsed_ms: at.elapsed().as_secs_f64() * 1e3,
            result,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_plain_photo_names_are_taken() {
        assert_eq!(
            plain_file_name("internal_000/Bebop_2/media/Bebop_2_2026-12-24T120000+0000_0001.jpg"),
            Some("Bebop_2_2026-12-24T120000+0000_0001.jpg")
        );
        assert_eq!(plain_file_name(".."), None);
        assert_eq!(plain_file_name("a/.."), None);
        assert_eq!(plain_file_name("evil name;rm.jpg"), None);
        assert!(is_photo("X.JPG") && !is_photo("X.mp4"));
    }

    #[test]
    fn config_refuses_zero_timeouts_and_climbing_folders() {
        assert!(MediaConfig::default().validate().is_ok());
        let zero = MediaConfig {
            attempts: 0,
            ..MediaConfig::default()
        };
        assert!(matches!(
            zero.validate(),
            Err(MediaError::Config {
                field: "attempts",
                ..
            })
        ));
        let climbing = MediaConfig {
            folder: "internal_000/../etc".into(),
            ..MediaConfig::default()
        };
        assert!(matches!(
            climbing.validate(),
            Err(MediaError::Config {
                field: "folder",
                ..
            })
        ));
        assert_eq!(MediaConfig::default().port(Some(2121)), 2121);
        assert_eq!(MediaConfig::default().port(None), 21);
    }

    /// `finish` returns while the timer thread still holds its sender (the
    /// daemon finishes the photos before the driver stops that thread), and
    /// the events sent before it are handled first.
    #[test]
    #[expect(clippy::disallowed_methods, reason = "a test's socket and clock")]
    fn finish_returns_while_the_timer_still_holds_its_sender() {
        let closed = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap();
        let client = MediaClient::new(closed, MediaConfig::default()).unwrap();
        let dir =
            std::env::temp_dir().join(format!("skyframe-media-finish-{}", std::process::id()));
        let worker = PhotoWorker::spawn(client, dir).unwrap();
        let timer_end = worker.events().unwrap();
        timer_end.report(
            Instant::now(),
            PictureEvent::Failed,
            PictureEventError::MemoryFull,
        );
        let (done, finished) = channel();
        std::thread::spawn(move || {
            let _ = done.send(worker.finish());
        });
        let reports = finished
            .recv_timeout(Duration::from_secs(30))
            .expect("finish returned");
        assert_eq!(reports.len(), 1);
        assert!(matches!(reports[0].result, Err(MediaError::StoreFull)));
        drop(timer_end);
    }

    #[test]
    fn sha256_of_abc_is_the_standard_one() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
