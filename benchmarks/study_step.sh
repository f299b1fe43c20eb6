# Sourced by the paper-study scripts: `step NAME manipred-args...` runs one manipred command, appends its
# output to $log and "NAME <wall seconds>" to $times (both set by the caller).
step() {
  local name=$1; shift
  local t0=$(date +%s)
  manipred "$@" >> "$log" 2>&1
  echo "$name $(( $(date +%s) - t0 ))" >> "$times"
}
