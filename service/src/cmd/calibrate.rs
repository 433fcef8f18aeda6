//! `pmtemp calibrate`.

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pmtemp calibrate` is not implemented yet (issue 4)")
}
