# Figure 4a: volume of the tets fully inside the sphere, over the dual mesh's,
# against the number of elements; the paper's anchors as points.
# gnuplot -e "outdir='DIR'" fig4a.gp  (reads DIR/fig4_aniso.csv, fig4_iso.csv, fig4_staged*.csv)
set terminal pngcairo size 900,600
set output outdir.'/fig4a.png'
set datafile separator ','
set key bottom right
set logscale x
set xlabel 'elements (tets)'
set ylabel 'inside volume / dual mesh inside volume'
set grid
set title 'Figure 4a: inside-sphere volume against element count'
$anchors << EOD
10000,0.97
150000,0.95
EOD
plot outdir.'/fig4_aniso.csv' skip 1 using 3:6 with linespoints lw 2 pt 7 title 'anisotropic', \
     outdir.'/fig4_iso.csv' skip 1 using 3:6 with linespoints lw 2 pt 5 title 'isotropic (--iso)', \
     outdir.'/fig4_staged.csv' skip 1 using 3:6 with linespoints lw 2 pt 13 title 'anisotropic, staged (later stages from a finer mesh, metric from its vertices)', \
     outdir.'/fig4_staged2.csv' skip 1 using 3:6 with linespoints lw 2 pt 11 title 'staged from TELM 2, two-ring fit', \
     outdir.'/fig4_staged2h.csv' skip 1 using 3:6 with linespoints lw 2 pt 9 title 'the same with hmax 1', \
     $anchors using 1:2 with points pt 9 ps 2.5 lc rgb 'black' title 'paper: 97% at 10k (aniso), 95% needs >150k (iso)'
