"""Services every layer may use: whole-or-absent output files, chunked simulation with
progress, Meshcat recording to a self-contained HTML replay, and Drake's logger quieted
for one block. Imports nothing of the
package (the bottom layer)."""
