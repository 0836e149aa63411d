# shellcheck shell=bash
# Shared by the scripts in sitl/px4/ (source it; it only defines functions and constants):
# prerequisite checks that each say in one line what is missing, starting headless PX4 SIH
# instances, and stopping every child the script started.
#
# PX4 facts used here (PX4-Autopilot v1.16 / main; see sitl/px4/README.md for the sources):
#   - `build/px4_sitl_default/bin/px4 -i N -d ROOTFS_ETC` runs instance N without the pxh shell,
#     in the current directory (which becomes that instance's rootfs: parameters, logs, dataman).
#   - PX4_SYS_AUTOSTART=10040 selects the SIH quadrotor airframe (10040_sihsim_quadx); with
#     PX4_SIMULATOR=sihsim, px4-rc.simulator copies PX4_HOME_LAT/LON/ALT into SIH_LOC_LAT0/LON0/H0.
#   - px4-rc.mavlink opens the offboard (onboard-mode) link on local UDP 14580+N sending to 14540+N,
#     and the ground-station link on local UDP 18570+N sending to 14550; MAV_SYS_ID is N+1.
#   - `bin/px4-<module> --instance N ...` runs a command in the already running instance N.

# The build directory under $PX4_DIR/build; PX4_BUILD_TARGET overrides it (e.g. px4_sitl_sih).
readonly GUARDIAN_PX4_TARGET="${PX4_BUILD_TARGET:-px4_sitl_default}"
readonly GUARDIAN_PX4_AIRFRAME=10040
readonly GUARDIAN_PX4_MODEL=sihsim_quadx
readonly GUARDIAN_OFFBOARD_PORT_BASE=14540
readonly GUARDIAN_PX4_LOCAL_PORT_BASE=14580
readonly GUARDIAN_PX4_BOOT_TIMEOUT_S=60
# PX4's own default SIH location (SIH_LOC_LAT0, SIH_LOC_LON0, SIH_LOC_H0); used by the scripts.
# shellcheck disable=SC2034
readonly GUARDIAN_DEFAULT_ORIGIN="47.397742,8.545594,489.4"

# Parameters every SITL instance gets after boot, "NAME VALUE" per entry.
# The three offboard-safety values are the ones docs/deploy.md requires on a real vehicle;
# the first two only make sense in SITL (no RC transmitter, no ground station).
readonly GUARDIAN_SITL_PARAMS=(
	"COM_RC_IN_MODE 4"
	"NAV_DLL_ACT 0"
	"COM_OF_LOSS_T 0.5"
	"COM_OBL_RC_ACT 5"
	"COM_RCL_EXCEPT 0"
)

CHILD_PIDS=()
CHILD_NAMES=()

# Prints the calling script's header comment (from line 2 to the first non-comment line).
usage() {
	awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"
}

die() {
	echo "$(basename "$0"): $*" >&2
	exit 1
}

require_bash_4_3() {
	if ((BASH_VERSINFO[0] < 4 || (BASH_VERSINFO[0] == 4 && BASH_VERSINFO[1] < 3))); then
		die "bash 4.3 or later is needed (this is $BASH_VERSION)"
	fi
}

require_cmd() { # NAME HINT
	command -v "$1" >/dev/null 2>&1 || die "$1 not found: $2"
}

px4_build_dir() {
	echo "$PX4_DIR/build/$GUARDIAN_PX4_TARGET"
}

check_px4_checkout() {
	[[ -n "${PX4_DIR:-}" ]] || die "PX4_DIR is not set: export PX4_DIR=/path/to/PX4-Autopilot"
	[[ -d "$PX4_DIR" ]] || die "PX4_DIR=$PX4_DIR is not a directory"
	local build
	build="$(px4_build_dir)"
	[[ -x "$build/bin/px4" ]] || die "px4 binary not built: run make $GUARDIAN_PX4_TARGET in $PX4_DIR"
	[[ -e "$build/bin/px4-param" ]] || die "$build/bin/px4-param missing: rebuild with make $GUARDIAN_PX4_TARGET in $PX4_DIR"
	[[ -e "$build/etc/init.d-posix/airframes/${GUARDIAN_PX4_AIRFRAME}_${GUARDIAN_PX4_MODEL}" ]] ||
		die "SIH airframe ${GUARDIAN_PX4_AIRFRAME}_${GUARDIAN_PX4_MODEL} not in $build/etc: use PX4 v1.16 or later"
	[[ -e "$build/etc/init.d-posix/px4-rc.simulator" ]] ||
		die "$build/etc/init.d-posix/px4-rc.simulator missing: use PX4 v1.16 or later"
}

# Fails with one line if a UDP port is taken (only when `ss` from iproute2 is installed).
check_udp_port_free() { # PORT WHAT
	command -v ss >/dev/null 2>&1 || return 0
	if [[ -n "$(ss -Hlun "sport = :$1" 2>/dev/null)" ]]; then
		die "UDP port $1 ($2) is already in use: stop the program holding it (ss -ulpn 'sport = :$1')"
	fi
}

check_count() { # COUNT MAX
	if ! [[ "$1" =~ ^[0-9]+$ ]] || (($1 < 1 || $1 > $2)); then
		die "--count must be 1..$2, got '$1'"
	fi
}

# Prints "LAT LON ALT" for drone D: ORIGIN moved (D-1)*SPACING_M metres east.
drone_home() { # ORIGIN("LAT,LON,ALT") SPACING_M DRONE
	local origin=$1 spacing_m=$2 drone=$3
	awk -v origin="$origin" -v spacing="$spacing_m" -v drone="$drone" 'BEGIN {
		n = split(origin, o, ",")
		if (n != 3 || o[1] !~ /^-?[0-9.]+$/ || o[2] !~ /^-?[0-9.]+$/ || o[3] !~ /^-?[0-9.]+$/) exit 2
		if (spacing !~ /^[0-9.]+$/) exit 3
		pi = atan2(0, -1)
		# WGS-84 equatorial radius; east offset to longitude on the local parallel.
		dlon_deg = (drone - 1) * spacing / (6378137.0 * cos(o[1] * pi / 180)) * 180 / pi
		printf "%.7f %.7f %.2f\n", o[1], o[2] + dlon_deg, o[3]
	}' || die "--origin must be LAT,LON,ALT in degrees and metres and --spacing-m a number of metres (got '$origin', '$spacing_m')"
}

# Records a started child so cleanup stops it (children are stopped in reverse start order).
track_child() { # PID NAME
	CHILD_PIDS+=("$1")
	CHILD_NAMES+=("$2")
}

stop_child() { # PID GRACE_S
	local pid=$1 deadline=$((SECONDS + $2))
	kill -TERM "$pid" 2>/dev/null || return 0
	while kill -0 "$pid" 2>/dev/null && ((SECONDS < deadline)); do
		sleep 0.2
	done
	kill -KILL "$pid" 2>/dev/null || true
	wait "$pid" 2>/dev/null || true
}

cleanup() {
	local status=$?
	trap - EXIT INT TERM
	local i
	for ((i = ${#CHILD_PIDS[@]} - 1; i >= 0; i--)); do
		stop_child "${CHILD_PIDS[i]}" 10
	done
	exit "$status"
}

# Call before starting children. Job control (set -m) puts every child in its own process group,
# so a terminal's Ctrl-C reaches only this script, which then stops the children in order
# (PX4 would otherwise catch the SIGINT itself and exit before the guardians have landed).
install_cleanup() {
	set -m
	trap cleanup EXIT
	trap 'exit 130' INT
	trap 'exit 143' TERM
}

# Waits for any tracked child to end, names it, and returns 1 (cleanup then stops the rest).
wait_for_first_exit() {
	local status=0 i
	wait -n || status=$?
	for i in "${!CHILD_PIDS[@]}"; do
		if ! kill -0 "${CHILD_PIDS[i]}" 2>/dev/null; then
			echo "$(basename "$0"): ${CHILD_NAMES[i]} exited (status $status); stopping the rest" >&2
			break
		fi
	done
	return 1
}

px4_instance_running() { # INSTANCE
	"$(px4_build_dir)/bin/px4-param" --instance "$1" show SYS_AUTOSTART >/dev/null 2>&1
}

# Starts PX4 SIH for drone D (instance D-1) in RUN_DIR/px4-D and tracks it.
start_px4_instance() { # DRONE LAT LON ALT RUN_DIR
	local drone=$1 lat=$2 lon=$3 alt=$4 run_dir=$5
	local instance=$((drone - 1)) build work
	build="$(px4_build_dir)"
	work="$run_dir/px4-$drone"
	px4_instance_running "$instance" && die "PX4 instance $instance is already running: stop it first"
	check_udp_port_free $((GUARDIAN_OFFBOARD_PORT_BASE + instance)) "offboard API of drone $drone"
	check_udp_port_free $((GUARDIAN_PX4_LOCAL_PORT_BASE + instance)) "PX4 instance $instance"
	mkdir -p "$work"
	PX4_RUN_DIR="$run_dir"
	printf 'PX4_HOME_LAT=%s\nPX4_HOME_LON=%s\nPX4_HOME_ALT=%s\n' "$lat" "$lon" "$alt" >"$work/home.env"
	(
		cd "$work" || exit 1
		exec env PX4_SYS_AUTOSTART="$GUARDIAN_PX4_AIRFRAME" PX4_SIMULATOR=sihsim \
			PX4_SIM_MODEL="$GUARDIAN_PX4_MODEL" PX4_HOME_LAT="$lat" PX4_HOME_LON="$lon" PX4_HOME_ALT="$alt" \
			"$build/bin/px4" -i "$instance" -d "$build/etc" </dev/null >"$work/px4.log" 2>&1
	) &
	track_child "$!" "PX4 instance $instance (drone $drone)"
	echo "drone $drone: PX4 SIH instance $instance, MAV_SYS_ID $drone, home $lat $lon ${alt} m," \
		"offboard API udpin://0.0.0.0:$((GUARDIAN_OFFBOARD_PORT_BASE + instance)), log $work/px4.log"
}

# Fails unless SIH really starts drone D where PX4_HOME_LAT/LON asked: PX4 releases whose SIH_LOC_*
# parameters are integers in 1e-7 degrees (v1.15 and earlier, by third-party reports), or that ignore
# PX4_HOME_*, would put every drone somewhere else.
check_px4_home() { # DRONE LOG
	local drone=$1 log=$2 instance=$(($1 - 1)) name want got
	for name in LAT LON; do
		want="$(env_of_instance "$drone" "PX4_HOME_$name")"
		got="$("$(px4_build_dir)/bin/px4-param" --instance "$instance" show -q "SIH_LOC_${name}0" 2>>"$log")" ||
			die "PX4 instance $instance has no SIH_LOC_${name}0 parameter: see $log"
		# `param show -q` prints floats with 4 decimals (and SIH_LOC_* are float32): 1e-4 deg is ~11 m.
		awk -v a="$want" -v b="$got" 'BEGIN { d = a - b; exit !(d < 1e-4 && d > -1e-4) }' ||
			die "PX4 instance $instance put SIH at SIH_LOC_${name}0=$got, not $want: this PX4 does not map PX4_HOME_* to SIH (it needs float SIH_LOC_* in degrees; use a newer PX4)"
	done
}

# The value of VAR that drone D's PX4 was started with (recorded by start_px4_instance).
env_of_instance() { # DRONE VAR
	local var=$2 line
	while read -r line; do
		[[ "$line" == "$var="* ]] && { echo "${line#*=}"; return 0; }
	done <"$PX4_RUN_DIR/px4-$1/home.env"
	return 1
}

# Waits until PX4 drone D has run its startup script, checks where SIH put it, then applies
# GUARDIAN_SITL_PARAMS.
configure_px4_instance() { # DRONE RUN_DIR PID
	local drone=$1 run_dir=$2 pid=$3
	local instance=$((drone - 1)) log="$2/px4-$1/px4.log" deadline=$((SECONDS + GUARDIAN_PX4_BOOT_TIMEOUT_S))
	until grep -q "Startup script returned successfully" "$log" 2>/dev/null; do
		kill -0 "$pid" 2>/dev/null || die "PX4 instance $instance exited during start-up: see $log"
		grep -q "Startup script returned with return value" "$log" 2>/dev/null &&
			die "PX4 instance $instance start-up script failed: see $log"
		((SECONDS < deadline)) || die "PX4 instance $instance not up after ${GUARDIAN_PX4_BOOT_TIMEOUT_S} s: see $log"
		sleep 0.5
	done
	check_px4_home "$drone" "$log"
	local entry name value
	for entry in "${GUARDIAN_SITL_PARAMS[@]}"; do
		read -r name value <<<"$entry"
		"$(px4_build_dir)/bin/px4-param" --instance "$instance" set "$name" "$value" >>"$log" 2>&1 ||
			die "PX4 instance $instance refused 'param set $name $value': see $log"
	done
	echo "drone $drone: PX4 up; set ${GUARDIAN_SITL_PARAMS[*]}"
}
