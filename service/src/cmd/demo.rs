//! `pmtemp demo`.

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(_args: Args) -> anyhow::Result<()> {
    anyhow::bail!("`pmtemp demo` is not implemented yet (issue 5)")
}
