# Sourced by the device scripts: send FILE NAME puts FILE into $OUT as NAME, or as NAME.part0,
# part1, ... of 15 MB (cat NAME.part* > NAME) when it is larger: the device returns at most 8
# files of at most 16 MiB a call. Returns 1 (and sends nothing) when the parts would not fit.
send() {
  local size n; size=$(stat -c %s "$1"); n=$(( (size + 14999999) / 15000000 ))
  if (( n + $(ls "$OUT" | wc -l) > 8 )); then echo "not sent now: $2 ($size bytes in $n parts; OUT holds at most 8 files)"; return 1; fi
  if (( n <= 1 )); then cp "$1" "$OUT/$2"; else split -b 15000000 -d -a 1 "$1" "$OUT/$2.part"; fi
  echo "sent $2 ($size bytes$( (( n > 1 )) && echo ", $n parts: cat $2.part* > $2"))"
}
