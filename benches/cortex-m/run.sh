#!/usr/bin/env bash
# Cost of multirotor-compass on a Cortex-M4F (thumbv7em-none-eabihf, opt-level 3,
# fat LTO), measured in QEMU mps2-an386 under -icount shift=0.
#
#   benches/cortex-m/run.sh              # the cost table: default, fast-math and gnss-yaw builds
#   benches/cortex-m/run.sh --breakdown [fast-math]
#                                        # exact instructions per function of a few steps
#                                        # (QEMU's exec log: about 4 minutes)
#   benches/cortex-m/run.sh --size       # .text of the smallest firmware (size-minimal:
#                                        # new/with_calibration + step + persist), without
#                                        # and with the Earth-field model, and its largest
#                                        # symbols
#
# Any of these takes `--opt-level LEVEL` first (3, s or z; 3 by default): the
# release profile's opt-level, everything else (fat LTO, one codegen unit,
# panic = abort) as in Cargo.toml. Builds go to $CARGO_TARGET_DIR when it is
# set, else to target/ here.
#
# Installs QEMU and the ARM binutils when they are missing (Debian, as root or
# with sudo). Instructions are not cycles: no pipeline, FPU latency or flash
# wait states are modelled. Use them to compare designs and catch regressions.
set -euo pipefail
cd "$(dirname "$0")"
export CARGO_TERM_COLOR=never

opt_level=3
if [ "${1:-}" = --opt-level ]; then
    opt_level=${2:?"--opt-level takes 3, s or z"}
    shift 2
fi
case $opt_level in
    0 | 1 | 2 | 3 | s | z) ;;
    *) echo "run.sh: --opt-level $opt_level: not 0-3, s or z" >&2; exit 2 ;;
esac
export CARGO_PROFILE_RELEASE_OPT_LEVEL=$opt_level

as_root() { if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi; }

install_tools() {
    if command -v qemu-system-arm >/dev/null && command -v arm-none-eabi-size >/dev/null; then
        return
    fi
    echo "installing qemu-system-arm and binutils-arm-none-eabi" >&2
    local codename
    codename=$(. /etc/os-release && echo "${VERSION_CODENAME:-}")
    if [ "$codename" = bookworm ]; then
        # The image's qemu-utils comes from bookworm-backports but the source is
        # not configured: installing bookworm's QEMU 7.2 would pull ~166
        # packages and remove qemu-utils. Take QEMU from backports to match.
        if ! grep -rqs bookworm-backports /etc/apt/sources.list /etc/apt/sources.list.d/; then
            as_root tee /etc/apt/sources.list.d/bookworm-backports.sources >/dev/null <<'EOF'
Types: deb
URIs: http://deb.debian.org/debian
Suites: bookworm-backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
EOF
        fi
        as_root apt-get update -qq
        as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
            -t bookworm-backports qemu-system-arm qemu-utils binutils-arm-none-eabi >/dev/null
    else
        as_root apt-get update -qq
        as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
            qemu-system-arm binutils-arm-none-eabi >/dev/null
    fi
}

install_tools
rustup target add thumbv7em-none-eabihf >/dev/null 2>&1 || true

elf_dir=${CARGO_TARGET_DIR:-target}/thumbv7em-none-eabihf/release
qemu=(qemu-system-arm -machine mps2-an386 -cpu cortex-m4 -nographic -monitor none -serial none
    -semihosting-config enable=on,target=native -icount shift=0,align=off,sleep=off)

text_bytes() { arm-none-eabi-size -A "$1" | awk '$1 == ".text" { print $2 }'; }
# Code and its constant tables: what flash holds for it.
code_bytes() { arm-none-eabi-size -A "$1" | awk '$1 == ".text" || $1 == ".rodata" { n += $2 } END { print n }'; }

if [ "${1:-}" = --size ]; then
    elf=$elf_dir/size-minimal
    for features in "" earth-field; do
        flags=()
        [ -n "$features" ] && flags=(--features "$features")
        cargo build --release --quiet "${flags[@]}" --bin size-minimal
        if [ -z "$features" ]; then
            without=$(text_bytes "$elf")
            without_code=$(code_bytes "$elf")
            echo "== size-minimal (new/with_calibration + step + persist::to_bytes/from_bytes), opt-level $opt_level"
            printf '%-28s%8d\n' text "$without" "text+rodata" "$without_code"
            echo "largest symbols (bytes, inlined callees included):"
            arm-none-eabi-nm -C --size-sort -S "$elf" | awk '$3 ~ /^[tT]$/' | tail -n 15 |
                while read -r _ size _ name; do printf '%8d  %s\n' $((16#$size)) "$name"; done
        else
            echo "== with the Earth-field model (EarthField::at + set_earth_field)"
            printf '%-28s%8d  (+%d)\n' text "$(text_bytes "$elf")" $(($(text_bytes "$elf") - without)) \
                "text+rodata" "$(code_bytes "$elf")" $(($(code_bytes "$elf") - without_code))
        fi
    done
    exit 0
fi

if [ "${1:-}" = --breakdown ]; then
    cargo build --release --quiet --features "breakdown${2:+,$2}" --bin compass-cortex-m-bench
    elf=$elf_dir/compass-cortex-m-bench
    fifo=$(mktemp -u /tmp/compass-exec.XXXXXX)
    mkfifo "$fifo"
    trap 'rm -f "$fifo"' EXIT
    echo "exact instructions (exec log), N = 6, maths: ${2:-default}; markers:"
    echo "  1->2 first tick (Down), 3->4 typical tick (Down), 5->6 GNSS tick (Down),"
    echo "  7->8 the same typical tick with Euler attitude, 9->10 the same GNSS tick with Euler,"
    echo "  11->12 a tick that ends a hard-iron block, 13->14 .. 51->52 the twenty ticks after it,"
    echo "  53->54 the tick after the GNSS tick (which votes on its sample)"
    python3 insn_breakdown.py "$elf" "$fifo" &
    reader=$!
    "${qemu[@]}" -accel tcg,one-insn-per-tb=on -d exec,nochain -D "$fifo" -kernel "$elf"
    wait "$reader"
    exit 0
fi

for features in "" fast-math gnss-yaw; do
    flags=()
    [ -n "$features" ] && flags=(--features "$features")
    cargo build --release --quiet "${flags[@]}" --bin compass-cortex-m-bench
    cargo build --release --quiet "${flags[@]}" --bin size-probe
    with=$(text_bytes "$elf_dir/size-probe")
    with_code=$(code_bytes "$elf_dir/size-probe")
    cargo build --release --quiet --features "baseline${features:+,$features}" --bin size-probe
    without=$(text_bytes "$elf_dir/size-probe")
    without_code=$(code_bytes "$elf_dir/size-probe")
    echo
    echo "== CompassPipeline<6>::step on Cortex-M4F (QEMU mps2-an386, -icount shift=0), opt-level $opt_level, maths: ${features:-default}"
    "${qemu[@]}" -kernel "$elf_dir/compass-cortex-m-bench"
    printf '%-18s%8d%8s  %-17s%s\n' text $((with - without)) "" "<= 12288" \
        "bytes of .text that CompassPipeline::new + step add to a firmware ($with with, $without without: size-probe, down vector)"
    printf '%-18s%8d%8s  %-17s%s\n' "text+rodata" $((with_code - without_code)) "" "" \
        "bytes of flash with their constant tables"
done
