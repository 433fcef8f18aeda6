//! `pmtemp produce`.

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pmtemp produce` is not implemented yet (issue 5)")
}
