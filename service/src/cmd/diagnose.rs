//! `pmtemp diagnose`.

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pmtemp diagnose` is not implemented yet (issue 7)")
}
