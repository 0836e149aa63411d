#!/usr/bin/env bash
# Self-test of the orchestration in px4-sih.sh and dry-run.sh, against stand-in programs: a fake PX4
# build tree (bin/px4, bin/px4-param), a fake `guardian` and a fake `sitl.world.px4_feed`, all in a
# temporary directory. It checks the one-line prerequisite messages, what each PX4 instance is
# started with, the parameters set after boot, and the ordered shutdown (Ctrl-C to the process group,
# or a child exiting) with nothing left running. It says nothing about real PX4: the scripts have not
# been run against PX4 here. Run by .ci/check-deploy; needs bash 4.3+ and python3.
#
#   sitl/px4/selftest.sh
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
for cmd in python3 pgrep ps stat; do
	command -v "$cmd" >/dev/null 2>&1 || { echo "selftest: $cmd not found" >&2; exit 1; }
done
work="$(mktemp -d)"
script_pid=""
finish() {
	if [[ -n "$script_pid" ]] && kill -0 "$script_pid" 2>/dev/null; then
		kill -TERM -- "-$script_pid" 2>/dev/null || true
		wait "$script_pid" 2>/dev/null || true
	fi
	rm -rf "$work"
}
trap finish EXIT
set -m # each script under test gets its own process group, as in a terminal

fail() {
	echo "selftest: FAIL: $*" >&2
	for f in "$work"/out "$work"/state/events; do
		[[ -f "$f" ]] && { echo "--- $f" >&2; cat "$f" >&2; }
	done
	exit 1
}

state="$work/state"
px4_dir="$work/PX4-Autopilot"
build="$px4_dir/build/px4_sitl_default"
mkdir -p "$state" "$build/bin" "$build/etc/init.d-posix/airframes" "$work/bin" "$work/py/sitl" "$work/cwd"
touch "$build/etc/init.d-posix/airframes/10040_sihsim_quadx" "$build/etc/init.d-posix/px4-rc.simulator"
printf 'name = "selftest"\n' >"$work/mission.toml"

cat >"$build/bin/px4" <<'EOF'
#!/usr/bin/env bash
# stand-in for PX4: px4 -i N -d ETC
set -u
inst=$2
state=${GUARDIAN_SELFTEST_STATE:?}
{ env | grep '^PX4_' | sort; echo "args $*"; echo "cwd $PWD"; } >"$state/px4-$inst.env"
touch "$state/running-$inst"
stop() { rm -f "$state/running-$inst"; echo "px4 $inst $1" >>"$state/events"; exit 0; }
trap 'stop TERM' TERM
trap 'stop INT' INT
sleep 0.3
echo "INFO  [init] Startup script returned successfully"
while :; do sleep 0.1; done
EOF
cat >"$build/bin/px4-param" <<'EOF'
#!/usr/bin/env bash
# stand-in for the PX4 client: px4-param --instance N show|set ...
set -u
state=${GUARDIAN_SELFTEST_STATE:?}
inst=$2
shift 2
[[ -e "$state/running-$inst" ]] || { echo "PX4 server not running"; exit 1; }
case "$1 ${2:-} ${3:-}" in
"set "*) echo "$inst $2 $3" >>"$state/params" ;;
"show -q SIH_LOC_LAT0" | "show -q SIH_LOC_LON0")
	value="$(sed -n "s/^PX4_HOME_${3:8:3}=//p" "$state/px4-$inst.env")"
	# GUARDIAN_SELFTEST_INT_SIH mimics a PX4 whose SIH_LOC_* are integers: the degrees truncate.
	[[ -n "${GUARDIAN_SELFTEST_INT_SIH:-}" ]] && value="${value%%.*}"
	[[ -n "${GUARDIAN_SELFTEST_INT_SIH:-}" ]] || value="$(printf '%4.4f' "$value")" # PX4's "%4.4f"
	echo "$value" ;;
esac
exit 0
EOF
cat >"$work/bin/guardian" <<'EOF'
#!/usr/bin/env bash
# stand-in for `guardian run ...`
set -u
state=${GUARDIAN_SELFTEST_STATE:?}
drone=$5
echo "$$" >"$state/guardian-$drone.pid"
echo "guardian $*" >>"$state/started"
trap 'echo "guardian $drone TERM" >>"$state/events"; exit 0' TERM
trap 'echo "guardian $drone INT" >>"$state/events"; exit 0' INT
while :; do sleep 0.1; done
EOF
: >"$work/py/sitl/__init__.py"
mkdir -p "$work/py/sitl/world"
: >"$work/py/sitl/world/__init__.py"
cat >"$work/py/sitl/world/px4_feed.py" <<'EOF'
"""stand-in for the world feeder"""
import os, signal, sys, time
state = os.environ["GUARDIAN_SELFTEST_STATE"]
with open(os.path.join(state, "started"), "a") as f:
    f.write("world_feed " + " ".join(sys.argv[1:]) + "\n")
def stop(signum, frame):
    with open(os.path.join(state, "events"), "a") as f:
        f.write("world_feed %s\n" % signal.Signals(signum).name[3:])
    sys.exit(0)
signal.signal(signal.SIGTERM, stop)
signal.signal(signal.SIGINT, stop)
while True:
    time.sleep(0.1)
EOF
# Interpreters that cannot see an installed Guardian (no site-packages), so the real sitl package,
# once it has a world_feed, never stands in for the fake one: -S keeps PYTHONPATH, -I -S ignores it too.
python3_path="$(command -v python3)"
printf '#!/bin/sh\nexec %q -S "$@"\n' "$python3_path" >"$work/bin/python-stub"
printf '#!/bin/sh\nexec %q -I -S "$@"\n' "$python3_path" >"$work/bin/python-isolated"
chmod +x "$build/bin/px4" "$build/bin/px4-param" "$work/bin/guardian" "$work/bin/python-stub" "$work/bin/python-isolated"

export GUARDIAN_SELFTEST_STATE="$state"
run_env=(env PATH="$work/bin:$PATH" PX4_DIR="$px4_dir" PYTHON="$work/bin/python-stub" PYTHONPATH="$work/py")

reset_state() {
	rm -rf "$state"
	mkdir -p "$state"
	: >"$state/events"
}

# Starts a script in the background (own process group) with output in $work/out.
start_script() {
	(cd "$work/cwd" && exec "${run_env[@]}" "$@") >"$work/out" 2>&1 &
	script_pid=$!
}

wait_for_output() { # TEXT
	local deadline=$((SECONDS + 30))
	until grep -qF "$1" "$work/out" 2>/dev/null; do
		kill -0 "$script_pid" 2>/dev/null || fail "script exited before printing '$1'"
		((SECONDS < deadline)) || fail "no '$1' after 30 s"
		sleep 0.1
	done
}

wait_for_line() { # FILE LINE WHAT
	local deadline=$((SECONDS + 30))
	until grep -qxF "$2" "$1" 2>/dev/null; do
		((SECONDS < deadline)) || fail "$3: no line '$2' in $1 after 30 s: $(cat "$1" 2>/dev/null)"
		sleep 0.1
	done
}

wait_for_exit() { # EXPECTED_STATUS
	local status=0
	wait "$script_pid" || status=$?
	script_pid=""
	[[ $status -eq $1 ]] || fail "exit status $status, expected $1"
}

expect_events() { # EXPECTED LINES...
	local expected actual
	expected="$(printf '%s\n' "$@")"
	actual="$(cat "$state/events")"
	[[ "$actual" == "$expected" ]] || fail "shutdown order: got [$actual], expected [$expected]"
}

expect_nothing_running() {
	local left
	left="$(pgrep -f "$work/" || true)"
	[[ -z "$left" ]] || fail "processes left running: $(ps -o pid=,args= -p "${left//$'\n'/,}")"
	compgen -G "$state/running-*" >/dev/null && fail "a PX4 stand-in did not stop: $(ls "$state")"
	return 0
}

# One line on stderr, exit status 1, containing TEXT.
expect_prerequisite_message() { # TEXT COMMAND...
	local text=$1 status=0 err
	shift
	err="$(cd "$work/cwd" && "$@" 2>&1 >/dev/null)" || status=$?
	[[ $status -eq 1 ]] || fail "'$*' exited $status, expected 1"
	[[ $(wc -l <<<"$err") -eq 1 && "$err" == *"$text"* ]] || fail "'$*' said [$err], expected one line with '$text'"
}

echo "== prerequisite messages =="
no_px4="$work/empty-px4"
mkdir -p "$no_px4"
expect_prerequisite_message "PX4_DIR is not set" env -u PX4_DIR "$here/px4-sih.sh"
expect_prerequisite_message "px4 binary not built: run make px4_sitl_default in $no_px4" \
	env PX4_DIR="$no_px4" "$here/px4-sih.sh"
expect_prerequisite_message "--count must be 1..10" env PX4_DIR="$px4_dir" "$here/px4-sih.sh" --count 11
expect_prerequisite_message "--mission FILE is required" "${run_env[@]}" "$here/dry-run.sh"
expect_prerequisite_message "--count must be 1..2" "${run_env[@]}" "$here/dry-run.sh" --mission "$work/mission.toml" --count 3
expect_prerequisite_message "module sitl.world.px4_feed not importable" \
	env PATH="$work/bin:$PATH" PX4_DIR="$px4_dir" PYTHON="$work/bin/python-isolated" \
	"$here/dry-run.sh" --mission "$work/mission.toml"
expect_prerequisite_message "guardian not found" \
	env PATH="/usr/bin:/bin" PX4_DIR="$px4_dir" "$here/dry-run.sh" --mission "$work/mission.toml"

echo "== a PX4 that does not put SIH where PX4_HOME_* says =="
reset_state
status=0
err="$(cd "$work/cwd" && GUARDIAN_SELFTEST_INT_SIH=1 "${run_env[@]}" "$here/px4-sih.sh" --count 1 --run-dir "$work/run-int" 2>&1 >/dev/null)" ||
	status=$?
[[ $status -eq 1 && "$err" == *"put SIH at SIH_LOC_LAT0=47, not 47.3977420: this PX4 does not map PX4_HOME_* to SIH"* ]] ||
	fail "integer SIH_LOC_* not detected (exit $status): $err"
expect_events "px4 0 TERM"
expect_nothing_running

echo "== px4-sih.sh --count 3, then Ctrl-C to its process group =="
reset_state
start_script "$here/px4-sih.sh" --count 3 --origin 47.0,8.0,400 --spacing-m 100 --run-dir "$work/run-a"
wait_for_output "all 3 PX4 instances up"
kill -INT -- "-$script_pid"
wait_for_exit 130
expect_events "px4 2 TERM" "px4 1 TERM" "px4 0 TERM"
expect_nothing_running
[[ $(grep -c . "$state/params") -eq 15 ]] || fail "expected 5 parameters set on each of 3 instances: $(cat "$state/params")"
for p in "COM_RC_IN_MODE 4" "NAV_DLL_ACT 0" "COM_OF_LOSS_T 0.5" "COM_OBL_RC_ACT 5" "COM_RCL_EXCEPT 0"; do
	grep -qx "2 $p" "$state/params" || fail "instance 2 did not get '$p'"
done
# Drone 3 starts 2 x 100 m east of the origin: longitude 8 + 200 m / (R cos 47 deg), in degrees.
lon3="$(python3 -c 'import math; print(f"{8 + math.degrees(200 / (6378137.0 * math.cos(math.radians(47)))):.7f}")')"
for want in PX4_SYS_AUTOSTART=10040 PX4_SIMULATOR=sihsim PX4_SIM_MODEL=sihsim_quadx PX4_HOME_LAT=47.0000000 \
	"PX4_HOME_LON=$lon3" PX4_HOME_ALT=400.00 "args -i 2 -d $build/etc" "cwd $work/run-a/px4-3"; do
	grep -qxF "$want" "$state/px4-2.env" || fail "PX4 instance 2 not started with '$want': $(cat "$state/px4-2.env")"
done

echo "== dry-run.sh, then guardian 2 dies =="
reset_state
start_script "$here/dry-run.sh" --mission "$work/mission.toml" --run-dir "$work/run-b"
wait_for_output "dry run up"
wait_for_line "$state/started" "world_feed --mission $work/mission.toml --key $work/run-b/key" "world feed not started as agreed"
for d in 1 2; do
	wait_for_line "$state/started" \
		"guardian run --mission $work/mission.toml --drone $d --autopilot udpin://0.0.0.0:$((14539 + d)) --key $work/run-b/key" \
		"guardian $d not started as expected"
done
[[ $(stat -c %a "$work/run-b/key") == 600 && $(tr -d '\n' <"$work/run-b/key" | wc -c) -eq 64 ]] ||
	fail "generated key is not 64 hex characters with mode 0600"
kill -KILL "$(cat "$state/guardian-2.pid")"
wait_for_exit 1
grep -q "guardian run --drone 2 exited" "$work/out" || fail "the exit of guardian 2 was not reported"
expect_events "guardian 1 TERM" "world_feed TERM" "px4 1 TERM" "px4 0 TERM"
expect_nothing_running

echo "== dry-run.sh, then Ctrl-C to its process group =="
reset_state
start_script "$here/dry-run.sh" --mission "$work/mission.toml" --run-dir "$work/run-c"
wait_for_output "dry run up"
for d in 1 2; do
	wait_for_line "$state/started" \
		"guardian run --mission $work/mission.toml --drone $d --autopilot udpin://0.0.0.0:$((14539 + d)) --key $work/run-c/key" \
		"guardian $d not started as expected"
done
wait_for_line "$state/started" "world_feed --mission $work/mission.toml --key $work/run-c/key" "world feed not started as agreed"
kill -INT -- "-$script_pid"
wait_for_exit 130
expect_events "guardian 2 TERM" "guardian 1 TERM" "world_feed TERM" "px4 1 TERM" "px4 0 TERM"
expect_nothing_running

echo "== sitl/px4 selftest passed (stand-ins only; not a test against PX4) =="
