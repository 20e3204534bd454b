# Material legend: image colour -> material -> spectra.csv column (null: none)
materials:
- name: painted wall
  colour: [240, 60, 60]
  spectrum: paint_rutile
- name: plaster
  colour: [60, 60, 60]
  spectrum: plaster_gypsum
- name: concrete
  colour: [0, 0, 0]
  spectrum: concrete_calcite
- name: wood
  colour: [150, 90, 30]
  spectrum: wood_cellulose
- name: pvc
  colour: [40, 160, 40]
  spectrum: pvc
- name: polyethylene
  colour: [40, 80, 220]
  spectrum: polyethylene
- name: polystyrene
  colour: [230, 200, 40]
  spectrum: polystyrene
- name: glass
  colour: [80, 220, 230]
  spectrum: glass_silica
- name: steel
  colour: [150, 0, 200]
  spectrum: null
