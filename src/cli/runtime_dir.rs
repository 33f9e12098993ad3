//! Keeps the platform's Vulkan layers quiet on machines without a desktop session.
//!
//! Mesa's device-select layer (an implicit Vulkan layer, so every wgpu instance on Linux loads
//! it) calls `wl_display_connect` when the instance enables `VK_KHR_wayland_surface`, which wgpu
//! does whenever the driver offers it. Without an absolute `XDG_RUNTIME_DIR` (ssh sessions,
//! containers, CI, cron) libwayland then prints `error: XDG_RUNTIME_DIR is invalid or not set in
//! the environment.` to stderr, which reads like one of our `error:` lines. With any absolute
//! path it only fails to find a compositor socket there and stays silent, so the binary points
//! the variable at a private folder of its own before anything reads it. Owns nothing else; the
//! library never touches the environment.

/// Sets `XDG_RUNTIME_DIR` to `$TMPDIR/stylenet-runtime-<uid>` (created 0700, or reused when it is
/// ours, a real folder and 0700) when it is unset or not absolute, as libwayland requires. A
/// folder only the user can write, so no other user can plant a socket that a later connect
/// would reach. When no such folder can be had it leaves the environment alone (the only cost is
/// the stray line). Call first thing in `main`, while the process has one thread: changing the
/// environment while other threads read it is not safe.
#[cfg(target_os = "linux")]
pub fn ensure_runtime_dir() {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    let usable = |v: &std::ffi::OsStr| std::path::Path::new(v).is_absolute();
    if std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|v| usable(&v)) {
        return;
    }
    // The effective uid without a libc binding: /proc/self belongs to it.
    let Ok(uid) = std::fs::metadata("/proc/self").map(|m| m.uid()) else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("stylenet-runtime-{uid}"));
    let _ = std::fs::DirBuilder::new().mode(0o700).create(&dir);
    // symlink_metadata: a link planted under that name is refused, not followed.
    let private = std::fs::symlink_metadata(&dir)
        .is_ok_and(|m| m.is_dir() && m.uid() == uid && m.permissions().mode() & 0o777 == 0o700);
    if private && usable(dir.as_os_str()) {
        std::env::set_var("XDG_RUNTIME_DIR", &dir);
    }
}

/// Elsewhere libwayland is not in the way (macOS, Windows) or not worth the guess.
#[cfg(not(target_os = "linux"))]
pub fn ensure_runtime_dir() {}
