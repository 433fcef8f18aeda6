//! `pmtemp serve`.

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pmtemp serve` is not implemented yet (issue 5)")
}
