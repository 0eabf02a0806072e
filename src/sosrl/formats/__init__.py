"""The file formats of result and reproduction folders, shared by the code that writes them and the figures that
read them: names, layout and readers (`folders`), and the figures' inputs (`figures`: figure_inputs.json,
phase.npz, step_metrics.npz). numpy, json and `sosrl.io` only: the plots import nothing else of the package."""
