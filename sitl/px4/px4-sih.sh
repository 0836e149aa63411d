#!/usr/bin/env bash
# Start N headless PX4 SITL instances (SIH physics, no Gazebo) on the standard ports and keep them
# running until Ctrl-C. Drone D is PX4 instance D-1: MAV_SYS_ID D, offboard API on UDP 14540+D-1.
# Untested on the machines this repository is built on (no PX4 checkout): see sitl/px4/README.md.
#
#   PX4_DIR=~/PX4-Autopilot sitl/px4/px4-sih.sh [--count N] [--origin LAT,LON,ALT] [--spacing-m M]
#                                               [--run-dir DIR]
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# shellcheck source-path=SCRIPTDIR source=lib.sh
source "$here/lib.sh"

count=2
origin="$GUARDIAN_DEFAULT_ORIGIN"
spacing_m=10
run_dir=""
while (($#)); do
	case "$1" in
	--count) count="${2:?--count needs a value}"; shift 2 ;;
	--origin) origin="${2:?--origin needs LAT,LON,ALT}"; shift 2 ;;
	--spacing-m) spacing_m="${2:?--spacing-m needs metres}"; shift 2 ;;
	--run-dir) run_dir="${2:?--run-dir needs a directory}"; shift 2 ;;
	-h | --help) usage; exit 0 ;;
	*) die "unknown argument '$1' (try --help)" ;;
	esac
done

require_bash_4_3
check_count "$count" 10
check_px4_checkout
run_dir="${run_dir:-$(mktemp -d "${TMPDIR:-/tmp}/guardian-px4.XXXXXX")}"
mkdir -p "$run_dir"

install_cleanup
for ((drone = 1; drone <= count; drone++)); do
	home="$(drone_home "$origin" "$spacing_m" "$drone")"
	read -r lat lon alt <<<"$home"
	start_px4_instance "$drone" "$lat" "$lon" "$alt" "$run_dir"
	configure_px4_instance "$drone" "$run_dir" "${CHILD_PIDS[-1]}"
done
echo "all $count PX4 instances up (run directory $run_dir); Ctrl-C stops them"
wait_for_first_exit
