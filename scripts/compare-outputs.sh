#!/usr/bin/env bash
# Byte-identity of `depth`'s outputs between two builds, for refactors that must not change
# them: runs OLD and NEW `dualbracket` on each stack (default and thesis methods) and compares
# every file they write. The report page and the summary carry timings, so report.html is
# compared with its timing figures ("0.12 s") blanked; everything else byte for byte.
#
#   scripts/compare-outputs.sh OLD_BIN NEW_BIN WORK_DIR STACK_DIR...
#
# A stack folder is anything `depth` takes. Exit status 1 when any file differs. SKIP names
# files not compared (e.g. SKIP="contact_sheet.png report.html" across a change of their
# rendering).
set -euo pipefail
old=$1 new=$2 work=$3
shift 3
status=0
for stack in "$@"; do
  name=$(basename "$stack")
  for method in dual thesis; do
    for bin in old new; do
      exe=$old; [ "$bin" = new ] && exe=$new
      "$exe" depth "$stack" --out "$work/$name-$method-$bin" --method "$method" --force --quiet
    done
    a="$work/$name-$method-old" b="$work/$name-$method-new"
    files=$(cd "$a" && ls)
    [ "$files" = "$(cd "$b" && ls)" ] || { echo "DIFFER $name $method: file lists"; status=1; }
    for f in $files; do
      case " ${SKIP:-} " in *" $f "*) continue ;; esac
      if [ "$f" = report.html ]; then
        if ! cmp -s <(sed -E 's/[0-9]+\.[0-9]+ s\b/T s/g' "$a/$f") \
                    <(sed -E 's/[0-9]+\.[0-9]+ s\b/T s/g' "$b/$f"); then
          echo "DIFFER $name $method: $f"; status=1
        fi
      elif ! cmp -s "$a/$f" "$b/$f"; then
        echo "DIFFER $name $method: $f"; status=1
      fi
    done
    echo "compared $name $method: $(echo $files | wc -w) files"
  done
done
exit $status
