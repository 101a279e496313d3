#!/usr/bin/env bash
# Lists the code that can reach a panic in an embedded build: every call into
# core's panic machinery, with the chain of inlined functions that leads to it
# (innermost first) and the source line of each.
#
#   examples/firmware/panic-paths.sh [ELF]
#
# ELF defaults to the release build of this example (build it without
# `prove-no-panic` first: with it, the link fails exactly when this list is not
# empty). Needs arm-none-eabi-objdump and -addr2line (binutils-arm-none-eabi).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
target_dir="${CARGO_TARGET_DIR:-$here/target}"
elf="${1:-$target_dir/thumbv7em-none-eabihf/release/compass-firmware-example}"

# The functions that only forward to the panic handler: a call to one of them
# is a panic path, wherever it comes from.
panicky='core::panicking::|core::option::(unwrap|expect)_failed|core::result::unwrap_failed|core::slice::index::|core::cell::panic_already|core::str::slice_error_fail|core::fmt::Formatter::pad|rust_begin_unwind'

arm-none-eabi-objdump -d -C --no-show-raw-insn "$elf" | awk -v pat="$panicky" '
    /^[0-9a-f]+ <.*>:$/ { fn = substr($0, index($0, "<") + 1); sub(/>:$/, "", fn); next }
    /\tb[l]?(\.w)?\t[0-9a-f]+ </ {
        callee = substr($0, index($0, "<") + 1); sub(/>.*$/, "", callee)
        if (callee ~ pat && fn !~ pat) { addr = $1; sub(/:$/, "", addr); print addr "\t" fn "\t" callee }
    }' | while IFS=$'\t' read -r addr fn callee; do
    echo "$fn calls $callee at 0x$addr:"
    arm-none-eabi-addr2line -e "$elf" -f -i -C "0x$addr" | paste - - |
        sed -e 's|^|    |' -e 's|/rustc/[0-9a-f]*/library/|<core>/|' -e "s|$HOME/.cargo/registry/src/[^/]*/||"
done
