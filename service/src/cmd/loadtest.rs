//! `pmtemp loadtest`.

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pmtemp loadtest` is not implemented yet (issue 6)")
}
