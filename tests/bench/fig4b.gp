# Figure 4b: mean and max Hausdorff distance (sphere -> boundary of the tets
# inside it), divided by the diagonal of the sphere's box, against elements.
# gnuplot -e "outdir='DIR'" fig4b.gp
set terminal pngcairo size 900,600
set output outdir.'/fig4b.png'
set datafile separator ','
set logscale xy
set xlabel 'elements (tets)'
set ylabel 'Hausdorff / bounding-box diagonal'
set grid
set key top right
set title 'Figure 4b: Hausdorff ratios (reference to mesh) against element count'
plot outdir.'/fig4_aniso.csv' skip 1 using 3:10 with linespoints lw 2 pt 7 title 'aniso mean', \
     outdir.'/fig4_aniso.csv' skip 1 using 3:11 with linespoints lw 2 pt 6 title 'aniso max', \
     outdir.'/fig4_iso.csv' skip 1 using 3:10 with linespoints lw 2 pt 5 title 'iso mean', \
     outdir.'/fig4_iso.csv' skip 1 using 3:11 with linespoints lw 2 pt 4 title 'iso max', \
     outdir.'/fig4_staged.csv' skip 1 using 3:10 with linespoints lw 2 pt 13 title 'staged mean', \
     outdir.'/fig4_staged.csv' skip 1 using 3:11 with linespoints lw 2 pt 12 title 'staged max', \
     outdir.'/fig4_staged2.csv' skip 1 using 3:10 with linespoints lw 2 pt 11 title 'staged2 mean', \
     outdir.'/fig4_staged2.csv' skip 1 using 3:11 with linespoints lw 2 pt 10 title 'staged2 max', \
     outdir.'/fig4_staged2h.csv' skip 1 using 3:10 with linespoints lw 2 pt 9 title 'staged2h mean', \
     outdir.'/fig4_staged2h.csv' skip 1 using 3:11 with linespoints lw 2 pt 8 title 'staged2h max'
