#!/usr/bin/env bash
# Screenshots of the MLflow UI for docs/tracking.md: a real `mlflow ui` of a Table 1 sweep,
# photographed by headless Chromium (apt-get install -y chromium).
#   docs/screenshots/take.sh /tmp/ui/mlflow.db [experiment]
# The store is made by, in a scratch directory /tmp/ui (the paper's budget, a few minutes):
#   python -m mpcil.run -m experiment=table1 progress=false
# Each page is opened at the address its link in the UI holds: the home page, the experiment
# (a click on its name), and the pages linked from the experiment's description (a second
# click), which the sweep wrote (mpcil.report.mlflow_ui).
set -euo pipefail
DB="$1"
EXPERIMENT="${2:-mpcil}"
OUT="$(cd "$(dirname "$0")" && pwd)"
PORT="$(python -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
URI="sqlite:///$DB"
python -m mlflow ui --backend-store-uri "$URI" --host 127.0.0.1 --port "$PORT" \
    >"$OUT/.ui.log" 2>&1 &
UI_PID=$!
trap 'kill "$UI_PID" 2>/dev/null || true; rm -f "$OUT/.ui.log"' EXIT
for _ in $(seq 120); do
    curl -fs "http://127.0.0.1:$PORT/health" >/dev/null && break
    sleep 1
done
read -r EXP CHILD TABLE ROWS FINDINGS FIGURE < <(python - "$URI" "$EXPERIMENT" <<'PY'
import re
import sys
from mlflow.tracking import MlflowClient
c = MlflowClient(tracking_uri=sys.argv[1])
e = c.get_experiment_by_name(sys.argv[2])
links = dict(re.findall(r"\[([^\]]+)\]\(([^)]+)\)", e.tags["mlflow.note.content"]))
runs = c.search_runs([e.experiment_id])
child = next(r for r in runs if r.data.tags.get("mpcil.row") == "row8_nnmpc_sl_sc_rate_d9_72")
print(e.experiment_id, child.info.run_id, links["Table 1"], links["its runs in the paper's order"],
      links["findings"], links["Figure 3"])
PY
)
BASE="http://127.0.0.1:$PORT/"
shot() {  # name url [width]
    chromium --headless=new --no-sandbox --disable-gpu --hide-scrollbars \
        --window-size="${3:-1900},950" --virtual-time-budget=15000 \
        --screenshot="$OUT/$1.png" "$2" >/dev/null 2>&1
}
shot home "$BASE"                                        # the home page
shot experiment "$BASE#/experiments/$EXP"                 # click 1: the experiment's name
shot table1 "$BASE$TABLE" 2300                            # click 2: "Table 1"
shot rows "$BASE$ROWS"                                    # or: "its runs in the paper's order"
shot findings "$BASE$FINDINGS" 2300
shot parent_figure "$BASE$FIGURE"
shot child_metrics "$BASE#/experiments/$EXP/runs/$CHILD?workflowType=machine_learning"
ls -l "$OUT"/*.png
