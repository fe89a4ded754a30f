# Sourced by the curve folders' run.sh: `pair "JOB A ARGS" "JOB B ARGS"` runs two curves.py jobs side by
# side (one thread each) and waits for both. The caller sets PY, CURVES, the array `common` (arguments
# every job shares) and LOGS (a path prefix: the jobs log to $LOGS-a.log and $LOGS-b.log).
# The job strings are word-split on purpose, so a quoted JSON value such as token_norm="center" arrives whole.
pair() {
  "$PY" "$CURVES" "${common[@]}" $1 > "$LOGS-a.log" 2>&1 &
  "$PY" "$CURVES" "${common[@]}" $2 > "$LOGS-b.log" 2>&1
  wait
}
