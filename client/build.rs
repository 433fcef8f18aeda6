//! Gives the C library (`libpmtemp_client.so`) a SONAME, so that programs linked against
//! it record `libpmtemp_client.so.<ABI>` and an installed newer build with the same ABI
//! replaces it without relinking. `scripts/install-client.sh` installs the file as
//! `libpmtemp_client.so.<crate version>` with the `.so.<ABI>` and `.so` links and a
//! pkg-config file.

/// The C ABI's compatibility number: bump it when a change to `include/pmtemp_client.h`
/// breaks programs built against the previous header (a struct layout, a function's
/// signature, the meaning of a code); adding functions or codes does not.
/// `scripts/install-client.sh` reads it from here.
const ABI_VERSION: u32 = 0;

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    if std::env::var("CARGO_CFG_TARGET_OS").as_deref() == Ok("linux") {
        println!("cargo:rustc-cdylib-link-arg=-Wl,-soname,libpmtemp_client.so.{ABI_VERSION}");
    }
}
