#!/usr/bin/env bash
# The dry run on the real autopilot code: PX4 SITL (SIH, headless) for each guardian, the world
# feeder (Target 1 broadcast and range feeds, `python -m sitl.world.px4_feed --mission FILE --key KEY`), and one
# `guardian run` per drone against its PX4 instance. Ctrl-C (or any child ending) stops everything.
# Untested on the machines this repository is built on (no PX4 checkout): see sitl/px4/README.md.
#
#   PX4_DIR=~/PX4-Autopilot sitl/px4/dry-run.sh --mission FILE [--count 1|2] [--key FILE]
#       [--origin LAT,LON,ALT] [--spacing-m M] [--run-dir DIR]
#
# Then, from another shell: guardian status --all; guardian start --all; guardian engage --all;
# guardian abort --all.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# shellcheck source-path=SCRIPTDIR source=lib.sh
source "$here/lib.sh"

mission=""
count=2
key=""
origin="$GUARDIAN_DEFAULT_ORIGIN"
spacing_m=10
run_dir=""
while (($#)); do
	case "$1" in
	--mission) mission="${2:?--mission needs a file}"; shift 2 ;;
	--count) count="${2:?--count needs a value}"; shift 2 ;;
	--key) key="${2:?--key needs a file}"; shift 2 ;;
	--origin) origin="${2:?--origin needs LAT,LON,ALT}"; shift 2 ;;
	--spacing-m) spacing_m="${2:?--spacing-m needs metres}"; shift 2 ;;
	--run-dir) run_dir="${2:?--run-dir needs a directory}"; shift 2 ;;
	-h | --help) usage; exit 0 ;;
	*) die "unknown argument '$1' (try --help)" ;;
	esac
done

python="${PYTHON:-python3}"
require_bash_4_3
[[ -n "$mission" ]] || die "--mission FILE is required"
[[ -f "$mission" ]] || die "mission file $mission not found"
check_count "$count" 2
check_px4_checkout
require_cmd guardian "install Guardian (python -m pip install -e .) in a virtual environment and activate it"
require_cmd "$python" "set PYTHON to the interpreter of Guardian's virtual environment"
find_world_feed='
import importlib.util, sys
try:
    found = importlib.util.find_spec("sitl.world.px4_feed") is not None
except ImportError:
    found = False
sys.exit(0 if found else 1)'
"$python" -c "$find_world_feed" >/dev/null 2>&1 ||
	die "module sitl.world.px4_feed not importable with $python: install Guardian in that environment"
if [[ -n "$key" ]]; then
	[[ -r "$key" ]] || die "key file $key not readable"
fi

run_dir="${run_dir:-$(mktemp -d "${TMPDIR:-/tmp}/guardian-px4.XXXXXX")}"
mkdir -p "$run_dir"
mission="$(cd "$(dirname "$mission")" && pwd)/$(basename "$mission")"
if [[ -z "$key" ]]; then
	key="$run_dir/key"
	(umask 077 && "$python" -c 'import secrets; print(secrets.token_hex(32))' >"$key")
fi

install_cleanup
for ((drone = 1; drone <= count; drone++)); do
	home="$(drone_home "$origin" "$spacing_m" "$drone")"
	read -r lat lon alt <<<"$home"
	start_px4_instance "$drone" "$lat" "$lon" "$alt" "$run_dir"
	configure_px4_instance "$drone" "$run_dir" "${CHILD_PIDS[-1]}"
done

"$python" -m sitl.world.px4_feed --mission "$mission" --key "$key" </dev/null >"$run_dir/world_feed.log" 2>&1 &
track_child "$!" "world feed"
echo "world feed: python -m sitl.world.px4_feed --mission $mission --key $key, log $run_dir/world_feed.log"

for ((drone = 1; drone <= count; drone++)); do
	url="udpin://0.0.0.0:$((GUARDIAN_OFFBOARD_PORT_BASE + drone - 1))"
	guardian run --mission "$mission" --drone "$drone" --autopilot "$url" --key "$key" \
		</dev/null >"$run_dir/guardian-$drone.log" 2>&1 &
	track_child "$!" "guardian run --drone $drone"
	echo "drone $drone: guardian run --autopilot $url, log $run_dir/guardian-$drone.log"
done

echo "dry run up (run directory $run_dir). From another shell:"
echo "  guardian status --all; guardian start --all; guardian engage --all; guardian abort --all"
echo "Ctrl-C stops the guardians first, then the world feed, then PX4."
wait_for_first_exit
