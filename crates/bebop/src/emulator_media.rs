//! The emulator's media store: each photo as a JPEG file in a Bebop 2 media
//! folder, served over anonymous FTP (libunftp) as the drone serves its own.
//!
//! Contract: [`MediaStore::start`] makes `<root>/internal_000/Bebop_2/media`
//! (the root a fresh folder under the system temp dir unless given) and,
//! unless the fault is [`MediaFault::FtpDown`], binds the FTP port on the
//! emulator's address (0 = any free port; [`MediaStore::ftp_port`] says which,
//! and the handshake reply names it as `c2d_user_port`) and serves the root
//! read-only in practice (the driver only lists and downloads) on one
//! thread running a current-thread tokio runtime; each connection gets its
//! own libunftp session. With `FtpDown` the port is taken and let go, so a
//! client's connect is refused. [`MediaStore::store`] encodes the picture
//! (8-bit BGR) as a JPEG and writes it as `Bebop_2_<date>T<time>+0000_<ms>.jpg`
//! on the emulator's wall clock (a shell: the name is the only use of it);
//! with [`MediaFault::MemoryFull`] nothing is written and the drone answers
//! `memoryFull`; with [`MediaFault::FileVanishes`] the file is written and
//! deleted at once, so the photo is reported taken but cannot be downloaded.
//! The FTP thread stops within 50 ms of the store's drop.

use std::net::{IpAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use skyframe_msgs::link::{CameraFrame, DroneLink};

use crate::emulator::DroneCore;
use crate::emulator_server::{EmulatorError, EmulatorStatus};
use crate::event::PictureEventError;
use crate::media::BEBOP2_MEDIA_FOLDER;

/// A media-store fault to inject.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MediaFault {
    #[default]
    None,
    /// PictureV2 fails with `memoryFull`; nothing is stored.
    MemoryFull,
    /// The photo is reported taken but its file is gone.
    FileVanishes,
    /// No FTP server: a client's connect is refused.
    FtpDown,
}

/// How the emulator keeps and serves its photos.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MediaOptions {
    /// The FTP root (the media folder is made under it); `None` = a fresh
    /// folder under the system temp dir.
    pub root: Option<PathBuf>,
    /// The FTP port; 0 = any free port.
    pub ftp_port: u16,
    pub fault: MediaFault,
}

#[derive(Debug, thiserror::Error)]
pub enum MediaStoreError {
    #[error("emulator media store: {what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    #[error("emulator media store: the photo is not a valid picture: {0}")]
    Encode(String),
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> MediaStoreError {
    let what = what.into();
    move |source| MediaStoreError::Io { what, source }
}

/// Why a photo was not stored (what the drone then tells the controller).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StoreRefusal {
    MemoryFull,
    /// The store failed (disk, encoder): the drone reports `unknown`.
    Failed(String),
}

/// The media folder and its FTP server.
pub struct MediaStore {
    root: PathBuf,
    folder: PathBuf,
    ftp_port: u16,
    fault: MediaFault,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl MediaStore {
    #[expect(
        clippy::disallowed_methods,
        reason = "the emulator's servers own their sockets, files and clock"
    )]
    pub fn start(bind: IpAddr, options: &MediaOptions) -> Result<Self, MediaStoreError> {
        let root = match &options.root {
            Some(root) => root.clone(),
            None => {
                let unix_ns = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_nanos())
                    .unwrap_or(0);
                std::env::temp_dir().join(format!(
                    "skyframe-emulator-media-{}-{unix_ns}",
                    std::process::id()
                ))
            }
        };
        let folder = root.join(BEBOP2_MEDIA_FOLDER);
        std::fs::create_dir_all(&folder).map_err(io(format!("create {}", folder.display())))?;
        let listener = TcpListener::bind((bind, options.ftp_port))
            .map_err(io(format!("bind FTP {bind}:{}", options.ftp_port)))?;
        let ftp_port = listener.local_addr().map_err(io("FTP address"))?.port();
        let stop = Arc::new(AtomicBool::new(false));
        let thread = if options.fault == MediaFault::FtpDown {
            // The port is let go: a connect to it is refused.
            drop(listener);
            None
        } else {
            listener
                .set_nonblocking(true)
                .map_err(io("FTP non-blocking"))?;
            let (root, stop) = (root.clone(), Arc::clone(&stop));
            Some(
                std::thread::Builder::new()
                    .name("bebop-emu-ftp".into())
                    .spawn(move || serve_ftp(listener, root, &stop))
                    .map_err(io("spawn bebop-emu-ftp"))?,
            )
        };
        tracing::info!(root = %root.display(), ftp_port, fault = ?options.fault, "emulator media store");
        Ok(Self {
            root,
            folder,
            ftp_port,
            fault: options.fault,
            stop,
            thread,
        })
    }

    pub fn ftp_port(&self) -> u16 {
        self.ftp_port
    }

    /// The FTP root.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The media folder the photos are written to.
    pub fn folder(&self) -> &Path {
        &self.folder
    }

    /// Store `frame` as the drone's next photo (a blank 640×360 picture when
    /// the emulator has no camera); its file name, or why not.
    #[expect(
        clippy::disallowed_methods,
        reason = "the emulator's servers own their sockets, files and clock"
    )]
    pub fn store(&self, frame: Option<&CameraFrame>) -> Result<String, StoreRefusal> {
        if self.fault == MediaFault::MemoryFull {
            return Err(StoreRefusal::MemoryFull);
        }
        let jpeg = match frame {
            Some(frame) => encode_jpeg(frame),
            None => encode_jpeg(&CameraFrame {
                width_px: 640,
                height_px: 360,
                bgr: vec![128; 640 * 360 * 3],
                ..CameraFrame::default()
            }),
        }
        .map_err(|e| StoreRefusal::Failed(e.to_string()))?;
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default();
        let stamp = crate::driver::utc_startup(now.as_secs());
        let base = format!(
            "Bebop_2_{}{}_{:03}",
            stamp.date,
            stamp.time,
            now.subsec_millis()
        );
        let mut name = format!("{base}.jpg");
        let mut n = 1;
        while self.folder.join(&name).exists() {
            n += 1;
            name = format!("{base}_{n}.jpg");
        }
        let path = self.folder.join(&name);
        std::fs::write(&path, &jpeg)
            .map_err(|e| StoreRefusal::Failed(format!("write {}: {e}", path.display())))?;
        if self.fault == MediaFault::FileVanishes {
            std::fs::remove_file(&path)
                .map_err(|e| StoreRefusal::Failed(format!("remove {}: {e}", path.display())))?;
        }
        tracing::info!(%name, bytes = jpeg.len(), fault = ?self.fault, "emulator stored a photo");
        Ok(name)
    }
}

impl Drop for MediaStore {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// An 8-bit BGR frame as a JPEG (quality 90).
pub fn encode_jpeg(frame: &CameraFrame) -> Result<Vec<u8>, MediaStoreError> {
    let pixels = frame.width_px as usize * frame.height_px as usize;
    if frame.bgr.len() != pixels * 3 || pixels == 0 {
        return Err(MediaStoreError::Encode(format!(
            "{}×{} px needs {} BGR bytes, got {}",
            frame.width_px,
            frame.height_px,
            pixels * 3,
            frame.bgr.len()
        )));
    }
    let rgb: Vec<u8> = frame
        .bgr
        .chunks_exact(3)
        .flat_map(|p| [p[2], p[1], p[0]])
        .collect();
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
        .encode(
            &rgb,
            frame.width_px,
            frame.height_px,
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| MediaStoreError::Encode(e.to_string()))?;
    Ok(jpeg)
}

/// The FTP thread: accept, one libunftp session per connection, until `stop`.
fn serve_ftp(listener: TcpListener, root: PathBuf, stop: &AtomicBool) {
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_io()
        .enable_time()
        .build()
    {
        Ok(runtime) => runtime,
        Err(error) => {
            tracing::error!(%error, "emulator FTP: no tokio runtime; photos cannot be downloaded");
            return;
        }
    };
    runtime.block_on(async move {
        let listener = match tokio::net::TcpListener::from_std(listener) {
            Ok(listener) => listener,
            Err(error) => {
                tracing::error!(%error, "emulator FTP: listener");
                return;
            }
        };
        while !stop.load(Ordering::Relaxed) {
            let accepted =
                tokio::time::timeout(Duration::from_millis(50), listener.accept()).await;
            let (stream, peer) = match accepted {
                Err(_elapsed) => continue,
                Ok(Err(error)) => {
                    tracing::warn!(%error, "emulator FTP: accept");
                    continue;
                }
                Ok(Ok(accepted)) => accepted,
            };
            // Opened here, fallibly, for this connection; the generator
            // below is called once per session and opens it again.
            if let Err(error) = unftp_sbe_fs::Filesystem::new(&root) {
                tracing::warn!(%peer, %error, root = %root.display(), "emulator FTP: session refused");
                continue;
            }
            let session_root = root.clone();
            let server = libunftp::ServerBuilder::new(Box::new(move || {
                #[expect(
                    clippy::expect_used,
                    reason = "the folder opened a moment ago for this connection; were it removed since, the panic ends only this session's task"
                )]
                unftp_sbe_fs::Filesystem::new(&session_root).expect("the FTP root opens")
            }))
            .greeting("Bebop 2 media (skyframe emulator)")
            .idle_session_timeout(30)
            .build();
            match server {
                Ok(server) => {
                    tokio::spawn(async move {
                        if let Err(error) = server.service(stream).await {
                            tracing::debug!(%peer, %error, "emulator FTP session ended");
                        }
                    });
                }
                Err(error) => tracing::warn!(%peer, %error, "emulator FTP: session refused"),
            }
        }
    });
}

/// The newest frame the emulator streamed: the picture a photo shows.
pub(crate) type NewestFrame = Arc<Mutex<Option<CameraFrame>>>;

pub(crate) fn lock_frame(frame: &NewestFrame) -> MutexGuard<'_, Option<CameraFrame>> {
    // A plain value: a poisoned lock still holds a usable frame.
    frame
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The radio thread's end of the media thread.
pub(crate) struct MediaLink {
    pub ftp_port: u16,
    pub newest_frame: NewestFrame,
    requests: Sender<()>,
    results: Receiver<Result<String, StoreRefusal>>,
}

impl MediaLink {
    /// Hand the core's photo requests to the store, and the store's answers
    /// back to the core (never blocks).
    pub fn exchange<W: DroneLink>(&self, core: &mut DroneCore<W>) {
        for _ in 0..core.take_photo_requests() {
            // A stopped media thread leaves the request unanswered: the
            // emulator is shutting down.
            let _ = self.requests.send(());
        }
        while let Ok(result) = self.results.try_recv() {
            core.photo_stored(result.map(drop).map_err(|refusal| match refusal {
                StoreRefusal::MemoryFull => PictureEventError::MemoryFull,
                StoreRefusal::Failed(_) => PictureEventError::Unknown,
            }));
        }
    }
}

type MediaThread = JoinHandle<Result<(), EmulatorError>>;

/// Start the store (its port bound here, so a bind error is the caller's)
/// and the thread that stores each requested photo.
pub(crate) fn media_thread(
    bind: IpAddr,
    options: &MediaOptions,
    status: &Arc<Mutex<EmulatorStatus>>,
) -> Result<(MediaLink, MediaThread), EmulatorError> {
    let store = MediaStore::start(bind, options)?;
    let ftp_port = store.ftp_port();
    {
        let mut status = status.lock().unwrap_or_else(|p| p.into_inner());
        status.media_ftp_port = Some(ftp_port);
        status.media_folder = Some(store.folder().to_path_buf());
    }
    let newest_frame: NewestFrame = Arc::new(Mutex::new(None));
    let (requests, inbox) = channel::<()>();
    let (outbox, results) = channel();
    let (frame, status) = (Arc::clone(&newest_frame), Arc::clone(status));
    let thread = std::thread::Builder::new()
        .name("bebop-emu-media".into())
        .spawn(move || {
            // Ends when the radio thread (the only sender) is gone.
            while inbox.recv().is_ok() {
                let picture = lock_frame(&frame).clone();
                let result = store.store(picture.as_ref());
                {
                    let mut status = status.lock().unwrap_or_else(|p| p.into_inner());
                    match &result {
                        Ok(name) => status.photos_stored.push(name.clone()),
                        Err(refusal) => {
                            tracing::warn!(?refusal, "emulator photo not stored");
                            status.photo_failures += 1;
                        }
                    }
                }
                if outbox.send(result).is_err() {
                    break;
                }
            }
            Ok(())
        })
        .map_err(|source| EmulatorError::Io {
            what: "spawn bebop-emu-media".into(),
            source,
        })?;
    Ok((
        MediaLink {
            ftp_port,
            newest_frame,
            requests,
            results,
        },
        thread,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_of_the_wrong_size_is_a_typed_error() {
        let bad = CameraFrame {
            width_px: 4,
            height_px: 4,
            bgr: vec![0; 5],
            ..CameraFrame::default()
        };
        assert!(matches!(encode_jpeg(&bad), Err(MediaStoreError::Encode(_))));
        let good = CameraFrame {
            width_px: 4,
            height_px: 2,
            bgr: vec![200; 24],
            ..CameraFrame::default()
        };
        let jpeg = encode_jpeg(&good).unwrap();
        assert_eq!(&jpeg[..2], &[0xFF, 0xD8], "a JPEG starts with SOI");
    }
}
