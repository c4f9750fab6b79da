# Shared by the scripts that start a separate diagnoser (source it from the repository
# root): the release binary, a model for a config, and a free loopback port.

bin=target/release/markov-fdi

# Build the release binary once.
ensure_release_bin() {
  [[ -x $bin ]] || cargo build --release --quiet
}

# Print the path of the model of config $1, training it once per build (kept in
# target/bench-models/).
model_for() {
  mkdir -p target/bench-models
  local model
  model=target/bench-models/$(basename "$1" .toml).json
  # Trained again when the binary is newer (the model file's schema may have changed).
  [[ $model -nt $bin ]] || $bin train --config "$1" --out "$model" --quiet > /dev/null
  echo "$model"
}

# Print a free TCP port on 127.0.0.1.
free_port() {
  python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'
}

# Wait until something listens on 127.0.0.1:$1, trying $2 times 50 ms apart (default
# 400: 20 s); fail (status 1) if process $3, when given, has ended, or at the last try.
wait_listening() {
  local tries=${2:-400}
  for _ in $(seq "$tries"); do
    (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null && return 0
    if [[ -n ${3:-} ]] && ! kill -0 "$3" 2>/dev/null; then return 1; fi
    sleep 0.05
  done
  return 1
}

# The CPU time (user + system, seconds) process $1 has used so far, from /proc.
cpu_of() {
  awk -v hz="$(getconf CLK_TCK)" '{ sub(/^.*\) /, ""); print ($12 + $13) / hz }' "/proc/$1/stat"
}
