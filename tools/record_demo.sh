#!/usr/bin/env bash
# Record one demo with exactly the cell spec's topics, as the converter expects them:
#   tools/record_demo.sh [--dry-run] NAME [SPEC] [extra ros2 bag record options...]
# Writes the rosbag2 folder NAME (MCAP storage, zstd chunk compression through the storage preset profile
# zstd_fast). SPEC is a cell spec YAML or a built-in name (default: cell_real). Stop with Ctrl-C; then check it
# with tools/inspect_bag.py NAME --spec SPEC and convert it with tools/convert_bags.py.
set -euo pipefail
usage() { sed -n '2,6p' "$0" | sed 's/^# \{0,1\}//'; }
if [[ $# -ge 1 && ( "$1" == -h || "$1" == --help ) ]]; then
    usage
    exit 0
fi
if [[ $# -lt 1 ]]; then
    usage >&2
    exit 2
fi
dry_run=0
if [[ "$1" == --dry-run ]]; then dry_run=1; shift; fi
name="$1"; shift
spec=cell_real
if [[ $# -gt 0 && "$1" != -* ]]; then spec="$1"; shift; fi
if [[ -e "$name" ]]; then
    echo "error: $name exists already; pick a new demo name" >&2
    exit 2
fi
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
python="${PYTHON:-python3}"
[[ -x "$here/../.venv/bin/python" && -z "${PYTHON:-}" ]] && python="$here/../.venv/bin/python"
mapfile -t topics < <("$python" - "$spec" <<'PY'
import sys
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_policy_node.data.bag_inspect import recording_topics
print("\n".join(recording_topics(load_cell_spec(sys.argv[1]))))
PY
)
if [[ ${#topics[@]} -eq 0 ]]; then
    echo "error: no topics from cell spec $spec" >&2
    exit 2
fi
cmd=(ros2 bag record -o "$name" -s mcap --storage-preset-profile zstd_fast --topics "${topics[@]}" "$@")
if [[ $dry_run -eq 1 ]]; then
    printf '%q ' "${cmd[@]}"; echo
    exit 0
fi
if ! command -v ros2 >/dev/null 2>&1; then
    echo "error: ros2 not found; source /opt/ros/jazzy/setup.bash (and your workspace) first" >&2
    exit 2
fi
echo "recording ${#topics[@]} topics of $spec into $name: ${topics[*]}"
exec "${cmd[@]}"
