#!/bin/sh
# Regenerates the tables in results/ (see README.md here for the sweeps that made the runs).
#
#   sh results/regen.sh            Table 1 (final, last 20), the reward-mode tables and the robust
#                                  rerun of CN-Expert's MACCA-OMAR cell (curves-robust.json.gz) and the
#                                  pp-credit / world-credit tables (curves-credit.json.gz) from the
#                                  committed record of every run's curve, curves.json.gz; with run
#                                  directories under runs/sweep (runs/sweep-credit), their runs are added to the record
#                                  first (a run already in it must be identical); likewise the
#                                  SMAC tables of results/smac-first/ from their records. Byte for byte
#                                  what is committed (a test checks it).
#   sh results/regen.sh figures    as above, then the figures and marl-eval JSON, on demand, into
#                                  results/generated/ (not committed): a learning-curve PNG per
#                                  cell and every table's JSON.
#   sh results/regen.sh ablations  the ablation tables, from their run directories under
#                                  runs/robust and runs/robust-ablation (not in the record: their
#                                  layouts read each run's configuration); `ablations-paper` the
#                                  paper-preset ones in results/paper-preset/ from runs/sweep and
#                                  runs/ablation.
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
# CN-Expert's MACCA-OMAR cell with the robust causal default (results/grid-robust-cn-expert.toml).
RR=results/curves-robust.json.gz
if [ -d runs/robust ]; then
  $M record "$RR" runs/robust --out "$RR"
fi
$M table "$RR" --layout mpe --tasks cn-expert --out results/table1-cn-robust
$M table "$RR" --layout mpe --last 20 --tasks cn-expert --out results/table1-cn-robust-last20
# pp-credit and world-credit: each predator's own reward (issue 23; results/grid-table1-credit.toml).
RC=results/curves-credit.json.gz
if [ -d runs/sweep-credit ]; then
  if [ -f "$RC" ]; then $M record "$RC" runs/sweep-credit --out "$RC"; else $M record runs/sweep-credit --out "$RC"; fi
fi
$M table "$RC" --layout mpe --out results/table1-credit
$M table "$RC" --layout rewards --out results/table1-credit-rewards
# The first SMAC results (issue 43; results/smac-first/README.md): the nine methods on 2s3z and
# 5m_vs_6m Expert, seed 0, the causal model's joint inputs; and MACCA with its own-first inputs.
RS=results/smac-first/record.json.gz
if [ -d runs/smac-first ]; then
  $M record "$RS" runs/smac-first --out "$RS"
fi
$M table "$RS" --layout rewards --out results/smac-first/table
RO=results/smac-first/record-own-first.json.gz
if [ -d runs/smac-macca-own-first ]; then
  if [ -f "$RO" ]; then $M record "$RO" runs/smac-macca-own-first --out "$RO"; else $M record runs/smac-macca-own-first --out "$RO"; fi
fi
$M table "$RO" --layout rewards --out results/smac-first/table-own-first
# Table 3's first pass (issue 47; results/smac-first/README.md): the four credit-assignment
# baselines on the same datasets and seed, beside the I-CQL and MACCA-CQL runs above.
RT=results/smac-first/record-credit.json.gz
if [ -d runs/sweep-smac-credit-first ]; then
  if [ -f "$RT" ]; then $M record "$RT" runs/sweep-smac-credit-first --out "$RT"; else $M record runs/sweep-smac-credit-first --out "$RT"; fi
fi
$M table "$RT" "$RS" --layout credit-baselines --out results/smac-first/table3
$M table "$RT" "$RS" --layout credit-baselines-returns --out results/smac-first/table3-returns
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
  # The CN-Expert ablations of MACCA-OMAR with the default (robust) causal settings, beside the
  # default's 5 seeds: results/grid-robust-cn-expert.toml and results/grid-robust-ablation-cn.toml.
  D=runs/robust/cn-expert/omar-macca
  A=runs/robust-ablation/cn-expert/omar-macca
  $M table $D $A-lambda1-* --layout lambda1 --out results/ablation-lambda1 --marl-eval
  $M table $D $A-lambda2-* --layout lambda2 --out results/ablation-lambda2 --marl-eval
  $M table $D $A-graph-* $A-no-h-clip --layout graph --out results/ablation-graph --marl-eval
  $M table $D $A-tcb --layout schedule --out results/ablation-schedule --marl-eval
  $M table $D $A-no-h-clip $A-h-* --layout h --out results/ablation-h --marl-eval
  # MACCA-OMAR on cn-sparse with the robust default (results/grid-robust-cn-sparse.toml).
  $M table runs/robust-sparse/cn-sparse-expert --layout sparse --out results/ablation-sparse-robust --marl-eval
  $M table runs/robust-sparse/cn-sparse-expert --layout sparse --last 20 --out results/ablation-sparse-robust-last20 --marl-eval
  ;;
ablations-paper)
  # The same ablations with the paper's causal settings (results/grid-ablation-cn*.toml), beside
  # Table 1's default runs in runs/sweep/cn-expert/omar-macca, into results/paper-preset/.
  P=results/paper-preset
  A=runs/ablation/cn-expert/omar-macca
  $M table runs/sweep/cn-expert/omar-macca $A-lambda1-* --layout lambda1 --out $P/ablation-lambda1 --marl-eval
  $M table runs/sweep/cn-expert/omar-macca $A-graph-* $A-no-h-clip --layout graph --out $P/ablation-graph --marl-eval
  $M table runs/sweep/cn-expert/omar-macca $A-tcb --layout schedule --out $P/ablation-schedule --marl-eval
  $M table runs/sweep/cn-expert/omar-macca $A-lambda2-* --layout lambda2 --out $P/ablation-lambda2 --marl-eval
  $M table runs/sweep/cn-expert/omar-macca $A-no-h-clip $(ls -d $A-h-* 2>/dev/null) --layout h --out $P/ablation-h --marl-eval
  # cn-sparse, OMAR and MACCA-OMAR with the paper's settings (results/grid-cn-sparse*.toml).
  $M table runs/ablation/cn-sparse-expert --layout sparse --out results/ablation-sparse --marl-eval
  $M table runs/ablation/cn-sparse-expert --layout sparse --last 20 --out results/ablation-sparse-last20 --marl-eval
  ;;
esac
