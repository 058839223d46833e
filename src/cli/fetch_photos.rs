//! `skyframe fetch-photos --config FILE [--dir DIR]`: download the photos on
//! the configured drone that the local photos folder does not have yet.
//!
//! The drone is `[backend.bebop] address`, its FTP media store on
//! `[backend.bebop.media] ftp_port` (0: 21, the Bebop 2's; no handshake is
//! made, so the port a handshake would announce is not known here) and in
//! `folder`; the local folder is `--dir`, else the one `skyframe run` saves
//! to (`local_dir`, or `<recording stem>-photos/` beside `[recorder] path`,
//! or `photos/`). Each listing and download is tried `attempts` times;
//! a photo already in the folder (by name) is not downloaded again. Prints
//! one line per photo saved, then a count; a failure is one line naming what
//! failed and where, exit 1.

use std::net::ToSocketAddrs;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use skyframe_bebop::media::MediaClient;
use skyframe_runtime::config::DaemonConfig;
use skyframe_runtime::photos::photos_dir;

#[derive(Debug, Args)]
pub struct FetchPhotosArgs {
    /// The daemon's config (skyframe.toml): the drone's address and media keys.
    #[arg(long)]
    config: PathBuf,
    /// Save here instead of the folder `skyframe run` saves to.
    #[arg(long)]
    dir: Option<PathBuf>,
}

pub fn run(args: FetchPhotosArgs) -> Result<()> {
    let text = std::fs::read_to_string(&args.config)
        .with_context(|| format!("cannot read config {}", args.config.display()))?;
    let config = DaemonConfig::from_toml_str(&text)
        .with_context(|| format!("config {} is invalid", args.config.display()))?;
    let bebop = &config.backend.bebop;
    let port = bebop.media.port(None);
    let address = (bebop.address.as_str(), port)
        .to_socket_addrs()
        .with_context(|| format!("cannot resolve the drone's address {:?}", bebop.address))?
        .next()
        .with_context(|| {
            format!(
                "the drone's address {:?} resolves to nothing",
                bebop.address
            )
        })?;
    let dir = args
        .dir
        .unwrap_or_else(|| photos_dir(&bebop.media.local_dir, config.record_path(None).as_deref()));
    let client = MediaClient::new(address, bebop.media.clone())?;
    // A bar on a terminal only (indicatif hides itself in pipes and CI).
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template("[{elapsed_precise}] {bar:30} {pos}/{len} photos {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let stored = client.download_missing(&dir, &mut |done, total, name| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
        bar.set_message(name.to_owned());
    });
    bar.finish_and_clear();
    let stored =
        stored.with_context(|| format!("fetching photos from {address} into {}", dir.display()))?;
    for photo in &stored {
        println!(
            "fetched {} ({} bytes, sha256 {})",
            photo.path.display(),
            photo.bytes,
            photo.sha256
        );
    }
    println!(
        "{} new photo(s) from {address}/{} in {}",
        stored.len(),
        bebop.media.folder,
        dir.display()
    );
    Ok(())
}
