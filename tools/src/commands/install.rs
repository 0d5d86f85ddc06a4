//! `xrfusion install` / `xrfusion uninstall`: registers the OpenXR layer (default) or, with
//! `--steamvr`, the SteamVR driver for the current user; `--prefix DIR` writes under DIR instead
//! of the real locations (tests). The OpenXR part is [`super::install_openxr`], the SteamVR part
//! [`super::install_steamvr`].

use std::path::PathBuf;

use clap::Args as ClapArgs;

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// Register the SteamVR driver instead of the OpenXR layer.
    #[arg(long)]
    pub steamvr: bool,
    /// Write under this directory instead of the user's real data / SteamVR locations.
    #[arg(long)]
    pub prefix: Option<PathBuf>,
}

pub fn install(args: Args) -> Result<(), String> {
    let msg = if args.steamvr {
        super::install_steamvr::install(args.prefix.as_deref())?
    } else {
        super::install_openxr::install(args.prefix.as_deref())?
    };
    println!("{msg}");
    Ok(())
}

pub fn uninstall(args: Args) -> Result<(), String> {
    let msg = if args.steamvr {
        super::install_steamvr::uninstall(args.prefix.as_deref())?
    } else {
        super::install_openxr::uninstall(args.prefix.as_deref())?
    };
    println!("{msg}");
    Ok(())
}
