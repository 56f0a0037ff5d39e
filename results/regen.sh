#!/bin/sh
# Regenerates the tables in results/ (see README.md here for the sweeps that made the runs).
#
#   sh results/regen.sh            Table 1 (final, last 20) and the reward-mode tables from the
#                                  committed record of every run's curve, curves.json.gz; with run
#                                  directories under runs/sweep, their runs are added to the record
#                                  first (a run already in it must be identical). Byte for byte
#                                  what is committed (a test checks it).
#   sh results/regen.sh figures    as above, then the figures and marl-eval JSON, on demand, into
#                                  results/generated/ (not committed): a learning-curve PNG per
#                                  cell and every table's JSON.
#   sh results/regen.sh ablations  the ablation tables, from their run directories under
#                                  runs/sweep/cn-expert and runs/ablation (not in the record: their
#                                  layouts read each run's configuration).
set -e
M=${MACCA:-macca}
R=results/curves.json.gz
if [ -d runs/sweep ]; then
  $M record "$R" runs/sweep --out "$R"
fi
REWARDS=cn-expert,cn-medium,pp-expert,world-expert
$M table "$R" --layout mpe --out results/table1
$M table "$R" --layout mpe --last 20 --out results/table1-last20
$M table "$R" --layout rewards --tasks $REWARDS --out results/rewards
$M table "$R" --layout rewards --tasks $REWARDS --best --out results/rewards-best
case "${1:-}" in
figures)
  G=results/generated
  mkdir -p $G
  $M table "$R" --layout mpe --out $G/table1 --marl-eval --curves
  $M table "$R" --layout mpe --last 20 --out $G/table1-last20 --marl-eval
  $M table "$R" --layout rewards --tasks $REWARDS --out $G/rewards --marl-eval --curves
  $M table "$R" --layout rewards --tasks $REWARDS --best --out $G/rewards-best --marl-eval
  $M figure "$R" --row 'Exp(CN)' --columns OMAR,MACCA-OMAR,GT-OMAR --out docs/figures/exp-cn-omar.png
  ;;
ablations)
  A=runs/ablation/cn-expert/omar-macca
  $M table runs/sweep/cn-expert/omar-macca $A-lambda1-* --layout lambda1 --out results/ablation-lambda1 --marl-eval
  $M table runs/sweep/cn-expert/omar-macca $A-graph-* $A-no-h-clip --layout graph --out results/ablation-graph --marl-eval
  $M table runs/sweep/cn-expert/omar-macca $A-tcb --layout schedule --out results/ablation-schedule --marl-eval
  $M table runs/ablation/cn-sparse-expert --layout sparse --out results/ablation-sparse --marl-eval
  $M table runs/ablation/cn-sparse-expert --layout sparse --last 20 --out results/ablation-sparse-last20 --marl-eval
  if ls -d $A-lambda2-* >/dev/null 2>&1; then
    $M table runs/sweep/cn-expert/omar-macca $A-lambda2-* --layout lambda2 --out results/ablation-lambda2 --marl-eval
  fi
  $M table runs/sweep/cn-expert/omar-macca $A-no-h-clip $(ls -d $A-h-* 2>/dev/null) --layout h --out results/ablation-h --marl-eval
  ;;
esac
