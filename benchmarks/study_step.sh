# Sourced by the paper-study scripts: `step NAME manipred-args...` runs one manipred command, appends its
# output to $log and "NAME <wall seconds>" to $times (both set by the caller).
step() {
  local name=$1; shift
  local t0=$(date +%s)
  manipred "$@" >> "$log" 2>&1
  echo "$name $(( $(date +%s) - t0 ))" >> "$times"
}
# `stamp FILE TITLE COMMAND`: heads a report written by `manipred report` with what made it, where and when.
stamp() {
  local file=$1 title=$2 cmd=$3 body
  [[ -f $file ]] || return 0  # no report: `manipred report` has already said why
  body=$(cat "$file")
  { echo "# $title"; echo
    echo "Command: \`$cmd\`  "
    echo "Machine: $(lscpu 2>/dev/null | sed -n 's/^Model name: *//p' | head -1), $(nproc) cores; $(date -u '+%Y-%m-%d %H:%M') UTC, commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)"
    echo; echo "$body"; } > "$file.tmp" && mv "$file.tmp" "$file"
}
