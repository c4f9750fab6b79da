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
