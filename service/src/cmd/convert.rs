//! `pmtemp convert`.

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pmtemp convert` is not implemented yet (issue 3)")
}
