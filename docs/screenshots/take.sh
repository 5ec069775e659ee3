#!/usr/bin/env bash
# Screenshots of the MLflow UI for docs/tracking.md: a real `mlflow ui` of a smoke sweep,
# photographed by headless Chromium (apt-get install -y chromium).
#   docs/screenshots/take.sh /tmp/ui/mlflow.db [experiment]
# The store is made by:
#   python -m mpcil.run -m experiment=human,row1_nn_bc,row4_nnmpc_sl_rate,row5_nnmpc_sl_rate_d9_72 \
#       budget=smoke demos.n_laps=4 tracking.uri=sqlite:////tmp/ui/mlflow.db \
#       hydra/launcher=joblib hydra.launcher.n_jobs=2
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
read -r EXP PARENT CHILD COMPARE < <(python - "$URI" "$EXPERIMENT" <<'PY'
import json, urllib.parse
import sys
from mlflow.tracking import MlflowClient
c = MlflowClient(tracking_uri=sys.argv[1])
e = c.get_experiment_by_name(sys.argv[2])
runs = c.search_runs([e.experiment_id])
parent = next(r for r in runs if r.data.tags.get("mpcil.kind") == "sweep")
child = next(r for r in runs if r.data.tags.get("mpcil.row") == "row5_nnmpc_sl_rate_d9_72")
rows = [r.info.run_id for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
compare = "runs=" + urllib.parse.quote(json.dumps(rows)) + "&experiments=" + urllib.parse.quote(
    json.dumps([e.experiment_id]))
print(e.experiment_id, parent.info.run_id, child.info.run_id, compare)
PY
)
BASE="http://127.0.0.1:$PORT/#/experiments/$EXP"
shot() {  # name url
    chromium --headless=new --no-sandbox --disable-gpu --hide-scrollbars \
        --window-size=1900,950 --virtual-time-budget=15000 \
        --screenshot="$OUT/$1.png" "$2" >/dev/null 2>&1
}
shot runs "$BASE/runs"
shot children "http://127.0.0.1:$PORT/#/compare-runs?$COMPARE"
shot parent_table "$BASE/runs/$PARENT/artifacts/table1.json"
shot parent_figure "$BASE/runs/$PARENT/artifacts/figure3.png"
shot child_metrics "$BASE/runs/$CHILD"
ls -l "$OUT"/*.png
